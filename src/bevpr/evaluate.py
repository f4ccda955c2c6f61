"""``python -m bevpr.evaluate ckpt_path=<ckpt>`` (``bevpr-evaluate``): evaluate a checkpoint.

The model and data config come from the checkpoint (its hyper-parameters are the resolved train
config); ``data.*`` and ``datamodule.*`` given on the command line override them. Writes
``test_queries.csv`` and ``test_metrics.json`` (or only the metrics for ``split=val``) into the
evaluation run folder and prints the recalls.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import lightning as L
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.data.inputs import build_datamodule

log = logging.getLogger(__name__)


def load_module(ckpt_path: str | Path):
    """The :class:`PlaceRecognitionModule` of a checkpoint (weights and config); CPU tensors."""
    from bevpr.training.module import PlaceRecognitionModule

    p = Path(ckpt_path)
    if not p.is_file():
        raise FileNotFoundError(f"ckpt_path={ckpt_path}: no such checkpoint file")
    return PlaceRecognitionModule.load_from_checkpoint(str(p), map_location="cpu", weights_only=False)


def run_evaluation(cfg: DictConfig) -> dict:
    module = load_module(cfg.ckpt_path)
    train_cfg = OmegaConf.create(module.hparams["cfg"])
    data_cfg = OmegaConf.merge(train_cfg.data, cfg.get("data") or {})
    dm_cfg = OmegaConf.merge(train_cfg.datamodule, cfg.get("datamodule") or {})
    dm_cfg.data = data_cfg
    datamodule = build_datamodule(dm_cfg, module.model.input_spec)
    out_dir = Path(cfg.paths.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg, resolve=True))
    callbacks = [instantiate(c) for c in (cfg.get("callbacks") or {}).values() if c is not None]
    trainer: L.Trainer = instantiate(cfg.trainer, callbacks=callbacks, logger=False)
    if cfg.split == "test":
        res = trainer.test(module, datamodule=datamodule)
    elif cfg.split == "val":
        res = trainer.validate(module, datamodule=datamodule)
    else:
        raise ValueError(f"split must be 'test' or 'val', got '{cfg.split}'")
    metrics = {k: float(v) for k, v in (res[0] if res else {}).items()}
    (out_dir / f"{cfg.split}_metrics.json").write_text(json.dumps(metrics, indent=1))
    log.info("%s metrics of %s: %s", cfg.split, cfg.ckpt_path, {k: round(v, 4) for k, v in metrics.items()})
    return metrics


@hydra.main(version_base="1.3", config_path="../../conf", config_name="evaluate")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_evaluation(cfg)


if __name__ == "__main__":
    main()
