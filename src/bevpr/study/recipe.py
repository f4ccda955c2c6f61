"""Recipe drift: a training about to join a study folder must train what that folder's runs trained.

A study's run folders are named by its overrides (:func:`bevpr.study.spec.expand_runs`), not by the whole
config, so a changed default (a new ``aggregator.centre``, a machine where ``precision=auto`` resolves
differently) would silently give the remaining seeds of an arm another recipe than its finished seeds, and the
study would compare runs that differ in more than their arm. Before a training starts,
:func:`recipe_drift` composes its config as ``bevpr.train`` will (``precision`` resolved on this machine) and
compares it with the ``config.yaml`` of the arm's runs already there (its own, when it resumes), both in the
canonical form of results grouping (:func:`bevpr.reporting.runs.canonical_config`): the seed and places on
disk are left out, and so are options newer than some runs at the value that reproduces those runs
(:data:`bevpr.config_legacy.LEGACY_VALUES`). Any other key that differs, or is missing on one side, is
reported.

A study whose runs predate a change restates their values under ``pinned:`` (applied to its trainings, not
part of the folder names).
"""

from __future__ import annotations

from pathlib import Path

import yaml

from bevpr.reporting.runs import canonical_config


def flatten(d: object, prefix: str = "") -> dict[str, object]:
    """Nested mappings -> {dotted.key: leaf}; lists are leaves."""
    if not isinstance(d, dict):
        return {prefix: d}
    out: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, dict) and v:
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def compose_train_config(overrides: tuple[str, ...]) -> dict:
    """The resolved config ``python -m bevpr.train <overrides>`` would run, with ``precision`` resolved here."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from omegaconf import OmegaConf

    import bevpr  # noqa: F401  (registers the OmegaConf resolvers)
    from bevpr.models.precision import resolve_config_precision
    from bevpr.study.spec import CONF_DIR

    keep = [o for o in overrides if not o.split("=", 1)[0].lstrip("+~").startswith(("hydra.", "hydra/"))]
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=[*keep, "paths.output_dir=."])
    GlobalHydra.instance().clear()
    resolve_config_precision(cfg)
    return OmegaConf.to_container(cfg, resolve=True)


def config_differences(new: dict, old: dict) -> list[str]:
    """``key: <new> (now) vs <old>`` for every key where two resolved train configs differ in their canonical
    form (:func:`~bevpr.reporting.runs.canonical_config`), sorted."""
    a, b = flatten(canonical_config(new)), flatten(canonical_config(old))
    diffs = (k for k in sorted(set(a) | set(b)) if a.get(k, "<absent>") != b.get(k, "<absent>"))
    return [f"{k}: {a.get(k, '<absent>')!r} (now) vs {b.get(k, '<absent>')!r}" for k in diffs]


def reference_config(run_dir: Path) -> Path | None:
    """The config.yaml a training in ``run_dir`` must match: its own (a resume), else the first of its arm's
    other seed folders (``run_dir.parent/seed*/config.yaml``, finished ones first)."""
    own = run_dir / "config.yaml"
    if own.is_file():
        return own
    siblings = sorted(p for p in run_dir.parent.glob("seed*/config.yaml") if p.parent != run_dir)
    done = [p for p in siblings if (p.parent / "test_summary.json").is_file()]
    return (done or siblings or [None])[0]


def drift_from(ref: Path, overrides: tuple[str, ...], ignore: tuple[str, ...] = ()) -> list[str]:
    """``<ref>: <difference>`` for every key where ``python -m bevpr.train <overrides>`` (composed here) differs
    from the run config ``ref`` (a ``config.yaml``), leaving out keys that start with a prefix in ``ignore``
    (e.g. ``("backbone.",)`` where two arms differ by design). An unreadable ``ref`` is one line saying so."""
    try:
        old = yaml.safe_load(ref.read_text()) or {}
    except yaml.YAMLError as e:
        return [f"{ref}: not valid YAML ({e}); move the folder aside to retrain it"]
    diffs = config_differences(compose_train_config(overrides), old)
    return [f"{ref}: {d}" for d in diffs if not d.startswith(ignore)]


def recipe_drift(run_dir: Path, overrides: tuple[str, ...]) -> list[str]:
    """Why a training with ``overrides`` must not start in ``run_dir`` (empty: it may). Each line names the
    reference config and one differing key."""
    ref = reference_config(run_dir)
    return [] if ref is None else drift_from(ref, overrides)
