"""``python -m bevpr.prepare data=<dataset>``: build a place dataset on disk.

Each ``conf/data/<name>.yaml`` carries a ``prepare`` node whose ``_target_`` is the function that
builds that dataset; it is called with the whole data config (``data_cfg``) and the options of
``conf/prepare.yaml`` (``options``), and returns the dataset root it wrote.
"""

from __future__ import annotations

import logging

from hydra.utils import get_method
from omegaconf import DictConfig, OmegaConf

from bevpr.cli import hydra_entry, run_cli
from bevpr.errors import ConfigError

log = logging.getLogger(__name__)


def run_prepare(cfg: DictConfig) -> str:
    """Dispatch to the dataset's prepare function; returns the prepared dataset root."""
    if "prepare" not in cfg.data or cfg.data.prepare is None:
        raise ConfigError(f"config key 'data.prepare' is missing for data={cfg.data.get('name', '?')}")
    fn = get_method(cfg.data.prepare._target_)
    kwargs = {k: v for k, v in OmegaConf.to_container(cfg.data.prepare, resolve=True).items() if k != "_target_"}
    root = fn(data_cfg=cfg.data, options=cfg.get("options", {}), **kwargs)
    log.info("prepared dataset at %s", root)
    return str(root)


@hydra_entry("bevpr-prepare", "prepare")
def _hydra_main(cfg: DictConfig) -> None:
    run_prepare(cfg)


def main() -> None:
    """Console entry ``bevpr-prepare``: user errors print one message (bevpr.cli)."""
    run_cli("bevpr-prepare", _hydra_main)


if __name__ == "__main__":
    main()
