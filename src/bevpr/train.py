"""``python -m bevpr.train`` (``bevpr-train``): train a place-recognition model with Lightning + Hydra.

The run folder (``hydra.run.dir``; one per job in a multirun) receives ``config.yaml`` (the resolved
config), ``checkpoints/{best,last}.ckpt`` (best on ``val/R@1``), TensorBoard logs under
``tensorboard/``, ``data_wait.json``, and after the test ``test_queries.csv`` / ``test_metrics.json`` /
``test_summary.json`` (:mod:`bevpr.reporting.run_files`).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import lightning as L
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.cli import hydra_entry, run_cli
from bevpr.data.files import atomic_write_text
from bevpr.data.inputs import build_datamodule

log = logging.getLogger(__name__)


def _instantiate_callbacks(cfg: DictConfig | None) -> list:
    if not cfg:
        return []
    out = []
    for node in cfg.values():
        if node is None or node.get("_target_") in (None, "null"):
            continue
        out.append(instantiate(node))
    return out


def resolve_ckpt_path(ckpt_path: str | None, output_dir: Path, search_root: Path) -> str | None:
    """``None`` -> None; ``last`` -> this run's ``checkpoints/last.ckpt`` if present, else the newest
    ``last.ckpt`` under ``search_root``; anything else must be an existing file. The file is checked to be a
    bevpr checkpoint (:class:`~bevpr.inference.errors.CheckpointError` naming it otherwise)."""
    from bevpr.inference.checkpoint import load_checkpoint

    if ckpt_path in (None, "", "null"):
        return None
    if str(ckpt_path) == "last":
        own = output_dir / "checkpoints" / "last.ckpt"
        found = [own] if own.is_file() else []
        if not found and search_root.is_dir():
            found = sorted(search_root.rglob("last.ckpt"), key=lambda p: p.stat().st_mtime)
            found = [p for p in found if output_dir not in p.parents]
            if found:
                log.info("ckpt_path=last: resuming from the newest last checkpoint %s", found[-1])
        if not found:
            raise FileNotFoundError(f"ckpt_path=last: no last.ckpt in {own.parent} nor under {search_root}")
        p = found[-1]
    else:
        p = Path(ckpt_path)
        if not p.is_file():
            raise FileNotFoundError(f"ckpt_path={ckpt_path}: no such checkpoint file")
    load_checkpoint(p)  # a corrupt or foreign file fails here, named, not deep inside Lightning's unpickling
    return str(p)


def run_training(cfg: DictConfig) -> dict:
    """Fit (and test) from a composed train config; returns the final metrics."""
    from bevpr.training.module import PlaceRecognitionModule

    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    from bevpr.allocator import apply_from_config
    from bevpr.models.precision import resolve_config_precision

    apply_from_config(cfg)  # before the first large tensor: glibc reuses freed blocks (fewer page faults)
    resolve_config_precision(cfg)  # `auto` -> the machine's choice, logged; config, checkpoint and results record it
    atomic_write_text(output_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    ckpt = resolve_ckpt_path(cfg.get("ckpt_path"), output_dir, Path(cfg.paths.root))  # a bad one fails first
    L.seed_everything(int(cfg.seed), workers=True)

    module = PlaceRecognitionModule(cfg)
    dm_cfg = cfg.datamodule
    datamodule = build_datamodule(dm_cfg, module.model.input_spec)

    callbacks = _instantiate_callbacks(cfg.get("callbacks"))
    logger = None
    if cfg.get("logger") and cfg.logger.get("_target_") not in (None, "null"):
        logger = instantiate(cfg.logger)
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=logger if logger else False)
    trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
    if cfg.get("test_after_fit", True):
        best = None
        for cb in callbacks:
            if isinstance(cb, L.pytorch.callbacks.ModelCheckpoint) and cb.monitor and cb.best_model_path:
                best = cb.best_model_path
        if cfg.get("cpu_allocator") == "reuse":
            from bevpr.allocator import release_for_inference

            log.info(release_for_inference())
        res = trainer.test(module, datamodule=datamodule, ckpt_path=best or None, weights_only=False)
        from bevpr.reporting.run_files import write_recall_results

        write_recall_results(trainer, output_dir, ("test",))  # test_metrics.json, test_summary.json, test_queries.csv
        if res:
            metrics.update({k: float(v) for k, v in res[0].items()})
    if logger is not None and hasattr(logger, "log_hyperparams"):
        hp = {
            "backbone": cfg.backbone.get("name"),
            "encoder": str(cfg.encoder.get("_target_")).rsplit(".", 1)[-1],
            "aggregator": str(cfg.aggregator.get("_target_")),
            "seed": int(cfg.seed),
            "batch_size": int(dm_cfg.batch_size),
            "lr": float(cfg.optimizer.get("lr", 0.0)),
            "max_epochs": int(cfg.trainer.max_epochs),
        }
        logger.log_hyperparams(hp, {f"hp/{k}": v for k, v in metrics.items() if "R@" in k})
    log.info("final metrics: %s", {k: round(v, 4) for k, v in metrics.items()})
    return metrics


@hydra_entry("bevpr-train", "train")
def _hydra_main(cfg: DictConfig) -> float:
    os.environ.setdefault("PYTHONWARNINGS", "ignore::UserWarning")
    metrics = run_training(cfg)
    return metrics.get("val/R@1", 0.0)  # for sweepers that optimize a value


def main() -> None:
    """Console entry ``bevpr-train``: user errors print one message (bevpr.cli)."""
    run_cli("bevpr-train", _hydra_main)


if __name__ == "__main__":
    main()
