"""Packaging beyond pyproject.toml: the Hydra configs in ``conf/`` ship inside the package as ``bevpr.conf``
(read as ``pkg://bevpr.conf`` by an installed bevpr; a source checkout reads ``conf/`` directly)."""

from setuptools import find_namespace_packages, find_packages, setup

CONF_GROUPS = [f"bevpr.conf.{p}" for p in find_namespace_packages("conf")]  # aggregator, data, hydra.launcher, ...

setup(
    packages=[*find_packages("src"), "bevpr.conf", *CONF_GROUPS],
    package_dir={"": "src", "bevpr.conf": "conf"},
    package_data={"bevpr": ["py.typed"], **{p: ["*.yaml"] for p in ["bevpr.conf", *CONF_GROUPS]}},
)
