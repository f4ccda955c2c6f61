"""The one checkpoint loader: a training checkpoint (or run folder) -> a ready :class:`PlaceModel`.

The training module (:class:`bevpr.training.module.PlaceRecognitionModule`) stores the resolved train
config as ``hyper_parameters["cfg"]`` and the PlaceModel weights under ``state_dict`` with the prefix
``model.``. :func:`load_place_model` rebuilds the model from that config alone with pretrained-weight
loading switched off (``backbone.pretrained=false``: the checkpoint's weights replace them, so no
ImageNet weights file is needed) and loads the weights strictly. Lightning is not needed.

A map carries a :func:`model_fingerprint` (hash of the model part of the config, of the input settings
and of the weights, descriptor dimension) so that a map is never used with another model.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from bevpr.inference.errors import CheckpointError

# parts of the resolved train config that define the model and its input (anything else - data
# sessions, optimizer, trainer - does not change a descriptor)
MODEL_CONFIG_KEYS = ("backbone", "encoder", "aggregator", "fusion", "lidar", "model")
INPUT_CONFIG_KEYS = ("image_size", "panorama_size", "panorama_elevation_deg")
_EXPECTED = (
    "expected a bevpr training checkpoint: a dict with 'state_dict' (PlaceModel weights under 'model.') and "
    "'hyper_parameters' -> 'cfg' (the resolved train config that python -m bevpr.train saves)"
)


def checkpoint_file(path: str | Path) -> Path:
    """A checkpoint file, or a run folder's ``checkpoints/best.ckpt`` (else ``last.ckpt``)."""
    p = Path(path)
    if p.is_dir():
        for cand in (
            p / "checkpoints" / "best.ckpt",
            p / "checkpoints" / "last.ckpt",
            p / "best.ckpt",
            p / "last.ckpt",
        ):
            if cand.is_file():
                return cand
        raise CheckpointError(
            f"checkpoint {p}: a folder without checkpoints/best.ckpt or checkpoints/last.ckpt; expected a bevpr "
            "training checkpoint file (<run>/checkpoints/best.ckpt) or a training run folder"
        )
    if not p.is_file():
        raise CheckpointError(
            f"checkpoint {p}: no such file; expected a bevpr training checkpoint (<run>/checkpoints/best.ckpt or "
            "last.ckpt written by python -m bevpr.train)"
        )
    return p


def load_checkpoint(path: str | Path) -> tuple[dict, dict, Path]:
    """Read a training checkpoint -> (resolved train config dict, PlaceModel state dict, file).

    A plain ``{"cfg": ..., "state_dict": ...}`` dict is accepted as well. The file is unpickled
    (``weights_only=False``, as Lightning checkpoints need): load only checkpoints you trust.
    """
    p = checkpoint_file(path)
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any failure to unpickle means: not a (complete) checkpoint
        raise CheckpointError(
            f"checkpoint {p}: cannot be read as a torch checkpoint (truncated or not a checkpoint? "
            f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}); {_EXPECTED}"
        ) from e
    if not isinstance(ckpt, Mapping):
        raise CheckpointError(f"checkpoint {p}: holds a {type(ckpt).__name__}, not a dict; {_EXPECTED}")
    hp = ckpt.get("hyper_parameters")
    cfg = hp.get("cfg") if isinstance(hp, Mapping) else None
    if cfg is None:
        cfg = ckpt.get("cfg")
    state = ckpt.get("state_dict")
    if not isinstance(cfg, Mapping) or not isinstance(state, Mapping):
        raise CheckpointError(
            f"checkpoint {p}: is not a bevpr checkpoint (top-level keys {sorted(ckpt)[:12]}); {_EXPECTED}"
        )
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    missing = [k for k in ("backbone", "encoder", "aggregator") if k not in cfg]
    if missing:
        raise CheckpointError(f"checkpoint {p}: its config lacks {missing}; {_EXPECTED}")
    if any(k.startswith("model.") for k in state):
        state = {k[len("model.") :]: v for k, v in state.items() if k.startswith("model.")}
    return dict(cfg), dict(state), p


def build_config(cfg: Mapping) -> DictConfig:
    """The checkpoint's config with pretrained-weight loading off (the checkpoint supplies the weights)."""
    build_cfg = OmegaConf.create(dict(cfg))
    if build_cfg.get("backbone") is not None:
        build_cfg.backbone.pretrained = False
        if "weights_path" in build_cfg.backbone:
            build_cfg.backbone.weights_path = None
    return build_cfg


@dataclass
class LoadedModel:
    """A PlaceModel rebuilt from a checkpoint: ``model`` (eval mode, CPU), ``cfg`` (the resolved train
    config dict it was trained with), ``path`` (the checkpoint file)."""

    model: torch.nn.Module
    cfg: dict
    path: Path


def load_place_model(path: str | Path) -> LoadedModel:
    """Rebuild the :class:`~bevpr.models.place_model.PlaceModel` of a checkpoint (or run folder) from
    the config inside it and load its weights strictly. Errors name the file and what was expected."""
    from bevpr.models.build import build_place_model

    cfg, state, p = load_checkpoint(path)
    try:
        model = build_place_model(build_config(cfg))
    except Exception as e:  # noqa: BLE001
        raise CheckpointError(
            f"checkpoint {p}: its config does not build a PlaceModel ({type(e).__name__}: {e})"
        ) from e
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as e:
        raise CheckpointError(
            f"checkpoint {p}: weights do not fit the model its config builds (a checkpoint of another code "
            f"version?): {str(e).splitlines()[0]}"
        ) from e
    return LoadedModel(model.eval(), cfg, p)


def descriptor_dim(model: torch.nn.Module) -> int:
    """D of a PlaceModel's descriptors (late fusion: the concatenation; otherwise the aggregator's)."""
    fusion = getattr(model, "fusion", None)
    if fusion is not None and getattr(fusion, "mode", None) == "late" and getattr(fusion, "out_dim", None):
        return int(fusion.out_dim)
    return int(getattr(model.aggregator, "out_dim", 0) or 0)


def _json_hash(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def weights_hash(state: Mapping[str, torch.Tensor]) -> str:
    """sha1 (16 hex digits) over the parameter and buffer names, shapes, dtypes and bytes."""
    h = hashlib.sha1()
    for k in sorted(state):
        t = state[k]
        if not torch.is_tensor(t):
            continue
        t = t.detach().cpu().contiguous()
        h.update(f"{k}:{tuple(t.shape)}:{t.dtype}".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()[:16]


def model_fingerprint(cfg: Mapping, model: torch.nn.Module, dim: int | None = None) -> dict:
    """What must agree between a map and the model that localizes in it."""
    cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    dm = cfg.get("datamodule") or {}
    model_part = {k: cfg.get(k) for k in MODEL_CONFIG_KEYS}
    if isinstance(model_part.get("backbone"), Mapping):  # where the initial weights came from does not matter
        model_part["backbone"] = {
            k: v for k, v in model_part["backbone"].items() if k not in ("pretrained", "weights_path")
        }
    return {
        "config_hash": _json_hash(model_part),
        "input_hash": _json_hash({k: dm.get(k) for k in INPUT_CONFIG_KEYS}),
        "weights_hash": weights_hash(model.state_dict()),
        "descriptor_dim": int(descriptor_dim(model) if dim is None else dim),
        "is_bev": bool(getattr(model, "is_bev", False)),
    }
