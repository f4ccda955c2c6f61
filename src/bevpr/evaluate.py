"""``python -m bevpr.evaluate ckpt_path=<ckpt>`` (``bevpr-evaluate``): evaluate a checkpoint.

The model and data config come from the checkpoint (its resolved train config); ``data.*`` and
``datamodule.*`` given on the command line override the checkpoint's, typed as for training
(``data.seed=7 data.test.queries=[query,night]``); a key the checkpoint's config lacks is refused
unless added with ``+`` (``+data.key=value``). Writes ``<split>_metrics.json``, ``<split>_summary.json``
(k/n and 95% intervals) and ``<split>_queries.csv`` into the run folder (``bevpr.reporting.run_files``).
"""

from __future__ import annotations

import json
import logging
import re
import sys
from collections.abc import Sequence
from pathlib import Path

import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.cli import hydra_entry, run_cli
from bevpr.data.inputs import build_datamodule as datamodule_for_model
from bevpr.errors import ConfigError

log = logging.getLogger(__name__)

CKPT_CONFIG_GROUPS = ("data", "datamodule")  # command-line keys merged into the checkpoint's config
_PLAIN = re.compile(rf"^({'|'.join(CKPT_CONFIG_GROUPS)})\.[^=]+=")
_COMMAND = {"line": None}  # the command as the user typed it (before the override rewrite), for results files


def typed_command(module: str) -> str:
    """``python -m <module> <arguments as typed>`` (recorded in results files)."""
    return _COMMAND["line"] or " ".join([f"python -m {module}", *sys.argv[1:]])


def load_module(ckpt_path: str | Path) -> tuple[L.LightningModule, dict]:
    """(LightningModule for ``trainer.test``, the checkpoint's resolved train config) of a checkpoint.

    The model is rebuilt from the checkpoint alone by :func:`bevpr.inference.checkpoint.load_place_model`
    (no pretrained backbone weights needed); errors name ``ckpt_path``.
    """
    from bevpr.inference.checkpoint import build_config, load_place_model
    from bevpr.inference.errors import CheckpointError
    from bevpr.training.module import PlaceRecognitionModule

    try:
        loaded = load_place_model(ckpt_path)
    except CheckpointError as e:
        raise CheckpointError(f"ckpt_path={ckpt_path}: {e}") from e
    module = PlaceRecognitionModule(build_config(loaded.cfg))
    module.model = loaded.model
    return module.eval(), loaded.cfg


def plain_overrides_to_forced(argv: Sequence[str]) -> list[str]:
    """``data.seed=7`` -> ``++data.seed=7`` (Hydra would refuse a key that evaluate.yaml does not declare);
    ``+data.x=`` and other arguments are kept as typed."""
    return ["++" + a if _PLAIN.match(a) else a for a in argv]


def _leaves(node, prefix: str) -> list[str]:
    if isinstance(node, DictConfig):
        out = []
        for k in node:
            out += _leaves(node[k], f"{prefix}.{k}")
        return out or [prefix]
    return [prefix]


def merge_into_checkpoint_config(train_cfg: DictConfig, cfg: DictConfig, forced: Sequence[str] = ()) -> DictConfig:
    """The checkpoint's train config with the evaluation config's ``data`` / ``datamodule`` merged in.

    A key given on the command line must exist in the checkpoint's config unless it was added with
    ``+`` (listed in ``forced`` as dotted keys); lists are replaced, not merged.
    """
    out = OmegaConf.create(OmegaConf.to_container(train_cfg, resolve=False))
    for group in CKPT_CONFIG_GROUPS:
        user = cfg.get(group)
        if not user:
            continue
        for key in _leaves(user, group):
            parent, _, leaf = key.rpartition(".")
            node = OmegaConf.select(out, parent)
            if key in forced or any(key.startswith(f + ".") for f in forced):
                continue
            if not isinstance(node, DictConfig) or leaf not in node:
                known = sorted(node.keys()) if isinstance(node, DictConfig) else []
                raise ConfigError(
                    f"{key}: not a key of the checkpoint's config (known under {parent}: {known}); "
                    f"add it with +{key}=<value> if that is meant"
                )
        out[group] = OmegaConf.merge(out.get(group) or {}, user)
    return out


def user_added_keys() -> list[str]:
    """Dotted keys the user added with a single ``+`` (from Hydra's task overrides)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return []
    return [o[1:].split("=", 1)[0] for o in HydraConfig.get().overrides.task if o.startswith("+") and o[1] != "+"]


def build_datamodule(module: L.LightningModule, merged: DictConfig) -> L.LightningDataModule:
    """The checkpoint's datamodule for its (merged) data config and its model's inputs."""
    return datamodule_for_model(OmegaConf.merge(merged.datamodule, {"data": merged.data}), module.model.input_spec)


def evaluation_trainer(cfg: DictConfig) -> tuple[L.Trainer, list]:
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    return instantiate(cfg.trainer, callbacks=callbacks, logger=False), callbacks


def run_evaluation(cfg: DictConfig) -> dict:
    from bevpr.evaluation.rig_check import check_rig_usable
    from bevpr.reporting.run_files import atomic_write_text, write_recall_results

    if cfg.split not in ("test", "val"):
        raise ConfigError(f"split must be 'test' or 'val', got '{cfg.split}'")
    from bevpr.allocator import apply_from_config

    apply_from_config(cfg)  # this run's own choice (not the checkpoint's): a property of the process, not the model
    module, train_cfg = load_module(cfg.ckpt_path)
    merged = merge_into_checkpoint_config(OmegaConf.create(train_cfg), cfg, user_added_keys())
    datamodule = build_datamodule(module, merged)
    out_dir = Path(cfg.paths.output_dir)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    atomic_write_text(out_dir / "checkpoint_config.yaml", OmegaConf.to_yaml(merged, resolve=True))
    datamodule.setup("test" if cfg.split == "test" else "validate")
    split = (datamodule.test_set if cfg.split == "test" else datamodule.val_set).split
    check_rig_usable(split.sessions, float(merged.data.get("bev_range", 32.0)), merged.data.get("z_range", [0, 8]))
    trainer, _ = evaluation_trainer(cfg)
    if cfg.split == "test":
        trainer.test(module, datamodule=datamodule)
    else:
        trainer.validate(module, datamodule=datamodule)
    metrics = write_recall_results(trainer, out_dir, (cfg.split,)).get(cfg.split, {})
    summary = out_dir / f"{cfg.split}_summary.json"
    if summary.is_file():
        from bevpr.reporting.results import markdown_table, results_doc, summary_rows

        rows = summary_rows(Path(str(cfg.ckpt_path)).name, json.loads(summary.read_text())["sessions"])
        print(markdown_table(results_doc(f"{cfg.split} recall", rows, command=typed_command("bevpr.evaluate"))))
    log.info("%s metrics written to %s", cfg.split, out_dir)
    return metrics


@hydra_entry("bevpr-evaluate", "evaluate")
def _hydra_main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_evaluation(cfg)


def main() -> None:
    """Console entry: ``data.*`` / ``datamodule.*`` overrides are accepted as typed (see the module doc)."""
    _COMMAND["line"] = " ".join(["python -m bevpr.evaluate", *sys.argv[1:]])
    sys.argv = [sys.argv[0], *plain_overrides_to_forced(sys.argv[1:])]
    run_cli("bevpr-evaluate", _hydra_main)


if __name__ == "__main__":
    main()
