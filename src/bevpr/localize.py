"""Localization with a trained model: a map of database frames, retrieval, position and heading.

Python API (no Lightning, no training data needed)::

    from bevpr.localize import Localizer
    loc = Localizer.from_checkpoint("outputs/train/.../checkpoints/best.ckpt")   # or the run folder
    loc.build_map(dataset_root, "db", region="test")      # embeds the database session
    loc.save_map("maps/db_test")                          # maps/db_test/{map.npz,map.json}
    results = loc.localize(batch)                         # a sample or a batch (DESIGN.md batch keys)
    results[0].position, results[0].heading               # top-1 map position (x, y) m; heading rad

CLI (Hydra, ``conf/localize.yaml``)::

    python -m bevpr.localize checkpoint=PATH map.root=DATASET map.session=db query.session=query \
        [map.region=test] [query.region=test] [map.path=maps/db_test] [top_k=5]

writes ``localize.csv`` (one row per query: top-k database frame ids and descriptor distances, the
top-1 map position and heading, and, where the query has a ground-truth pose, the position and heading
errors) and ``localize_summary.json`` into the run folder, and prints the median position / heading
errors and the share of queries within ``success_radius`` (2 m).

Heading (DESIGN.md conventions): yaw is radians counter-clockwise from map +x. For BEV models the
query's heading is ``yaw_db[top1] + estimate_yaw(query_polar, db_polar[top1])``, wrapped to
(-pi, pi]: :func:`bevpr.models.yaw.estimate_yaw` returns the yaw of the query rig *relative to the
reference* (entry k of the phase correlation scores ``query[..., s] = reference[..., s + k]``, a
query yaw of +k 2 pi / S), the same sign as the training target ``yaw_query - yaw_reference``. The
random-yaw augmentation (``T_body_cam <- R_z(d) T_body_cam``) turns a frame of yaw ``y`` into one of
yaw ``y - d``: that is what this module then reports. Panorama models give no heading (``None``).
The heading is resolved to one sector (2 pi / S, 3 deg for S = 120), refined by a parabola.

Polar BEVs for the yaw step (``polar=`` of :meth:`Localizer.build_map`): ``"store"`` keeps them for
every database frame as float16 (C x R x S x 2 bytes a frame: 1.2 MB at 128 x 40 x 120);
``"recompute"`` keeps none and re-embeds only the top-1 database frame of each query from the dataset
(one extra forward per query; the dataset must stay readable); ``"auto"`` (default) stores when the
total is at most ``max_polar_bytes`` (1 GiB) and recomputes otherwise.

A saved map carries a fingerprint of the model (hash of the model part of the resolved config, hash
of the weights, descriptor dimension); loading it into a different model is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import hydra
import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.data import keys
from bevpr.data.format import PlaceDatasetError, atomic_write_bytes, read_dataset
from bevpr.evaluation.index import FlatL2Index

log = logging.getLogger(__name__)

MAP_FORMAT_VERSION = 1
MAP_NPZ = "map.npz"
MAP_JSON = "map.json"
# parts of the resolved train config that define the model and its input (anything else - data
# sessions, optimizer, trainer - does not change a descriptor)
MODEL_CONFIG_KEYS = ("backbone", "encoder", "aggregator", "fusion", "lidar", "model")
INPUT_CONFIG_KEYS = ("image_size", "panorama_size", "panorama_elevation_deg")


class LocalizeError(ValueError):
    """Base class of the errors of this module; messages name the file and what was expected."""


class CheckpointError(LocalizeError):
    """The checkpoint is missing or is not a bevpr training checkpoint."""


class MapMismatchError(LocalizeError):
    """A saved map was built with a different model (or input settings) than the localizer's."""


def wrap_to_pi(a):
    """Angles (radians, scalar or array) wrapped to (-pi, pi]."""
    a = np.asarray(a, dtype=np.float64)
    return math.pi - np.mod(math.pi - a, 2 * math.pi)


# --------------------------------------------------------------------------------------------- checkpoint
def _checkpoint_file(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():  # a run folder (or its checkpoints/ folder): best, else last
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
    """Read a training checkpoint -> (resolved train config dict, model state dict, file).

    The training module (:class:`bevpr.training.module.PlaceRecognitionModule`) stores the resolved
    config as ``hyper_parameters["cfg"]`` and the PlaceModel weights under ``state_dict`` with the
    prefix ``model.``. A plain ``{"cfg": ..., "state_dict": ...}`` dict is accepted as well.
    The file is unpickled (``weights_only=False``, as Lightning checkpoints need): load only
    checkpoints you trust.
    """
    p = _checkpoint_file(path)
    try:
        ckpt = torch.load(p, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any failure to unpickle means: not a checkpoint
        raise CheckpointError(f"checkpoint {p}: cannot be read as a torch checkpoint ({type(e).__name__}: {e})") from e
    expected = (
        "expected a bevpr training checkpoint: a dict with 'state_dict' (PlaceModel weights under 'model.') and "
        "'hyper_parameters' -> 'cfg' (the resolved train config that python -m bevpr.train saves)"
    )
    if not isinstance(ckpt, Mapping):
        raise CheckpointError(f"checkpoint {p}: holds a {type(ckpt).__name__}, not a dict; {expected}")
    cfg = (ckpt.get("hyper_parameters") or {}).get("cfg") if isinstance(ckpt.get("hyper_parameters"), Mapping) else None
    if cfg is None:
        cfg = ckpt.get("cfg")
    state = ckpt.get("state_dict")
    if not isinstance(cfg, Mapping) or not isinstance(state, Mapping):
        raise CheckpointError(
            f"checkpoint {p}: is not a bevpr checkpoint (top-level keys {sorted(ckpt)[:12]}); {expected}"
        )
    if isinstance(cfg, DictConfig):
        cfg = OmegaConf.to_container(cfg, resolve=True)
    missing = [k for k in ("backbone", "encoder", "aggregator") if k not in cfg]
    if missing:
        raise CheckpointError(f"checkpoint {p}: its config lacks {missing}; {expected}")
    if any(k.startswith("model.") for k in state):
        state = {k[len("model.") :]: v for k, v in state.items() if k.startswith("model.")}
    return dict(cfg), dict(state), p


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


def model_fingerprint(cfg: Mapping, model: torch.nn.Module, descriptor_dim: int) -> dict:
    """What must agree between a map and the model that localizes in it."""
    cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    dm = cfg.get("datamodule") or {}
    model_part = {k: cfg.get(k) for k in MODEL_CONFIG_KEYS}
    for part in ("backbone",):  # weights come from the checkpoint: where they came from at training does not matter
        if isinstance(model_part.get(part), Mapping):
            model_part[part] = {k: v for k, v in model_part[part].items() if k not in ("pretrained", "weights_path")}
    return {
        "config_hash": _json_hash(model_part),
        "input_hash": _json_hash({k: dm.get(k) for k in INPUT_CONFIG_KEYS}),
        "weights_hash": weights_hash(model.state_dict()),
        "descriptor_dim": int(descriptor_dim),
        "is_bev": bool(getattr(model, "is_bev", False)),
    }


# --------------------------------------------------------------------------------------------- results, map
@dataclass
class LocalizationResult:
    """One query's answer.

    Attributes:
        db_indices: (k,) rows of the map, best first.
        db_frame_ids: (k,) frame ids of those database frames (the session's ``frame_id``).
        distances: (k,) descriptor (Euclidean) distances.
        position: (x, y) metres, the top-1 database frame's map position.
        heading: radians in (-pi, pi], CCW from map +x: top-1 database yaw + relative yaw; None for
            panorama models.
        relative_yaw: radians, the query rig's yaw relative to the top-1 database frame
            (:func:`bevpr.models.yaw.estimate_yaw`); None for panorama models.
        db_yaw: radians, the top-1 database frame's yaw.
    """

    db_indices: np.ndarray
    db_frame_ids: np.ndarray
    distances: np.ndarray
    position: tuple[float, float]
    heading: float | None
    relative_yaw: float | None
    db_yaw: float


@dataclass
class LocalizationMap:
    """Embedded database frames. Arrays (N, ...) aligned.

    ``polar`` is (N, C, R, S) float16 when stored, else None (recomputed from ``dataset_root`` /
    ``session`` / ``frames`` for the top-1 only).
    """

    descriptors: np.ndarray  # (N, D) float32
    positions: np.ndarray  # (N, 2) float64, metres
    yaws: np.ndarray  # (N,) float64, radians
    frame_ids: np.ndarray  # (N,) int64
    frames: np.ndarray  # (N,) int64 row of the session's frames table
    session: str
    region: str | None
    dataset_root: str
    fingerprint: dict
    polar: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    _index: FlatL2Index | None = field(default=None, repr=False)

    def __len__(self) -> int:
        return len(self.descriptors)

    @property
    def index(self) -> FlatL2Index:
        if self._index is None:
            self._index = FlatL2Index(self.descriptors.shape[1])
            self._index.add(self.descriptors)
        return self._index

    # ------------------------------------------------------------------ io
    def save(self, path: str | Path) -> Path:
        """Write ``<path>/map.npz`` (arrays) then ``<path>/map.json`` (metadata, fingerprint, npz hash),
        each atomically; the json is written last, so a map without it is incomplete."""
        path = Path(path)
        buf = io.BytesIO()
        arrays = {
            "descriptors": self.descriptors.astype(np.float32),
            "positions": self.positions.astype(np.float64),
            "yaws": self.yaws.astype(np.float64),
            "frame_ids": self.frame_ids.astype(np.int64),
            "frames": self.frames.astype(np.int64),
        }
        if self.polar is not None:
            arrays["polar"] = self.polar.astype(np.float16)
        np.savez(buf, **arrays)
        data = buf.getvalue()
        atomic_write_bytes(path / MAP_NPZ, data)
        meta = {
            "format_version": MAP_FORMAT_VERSION,
            "session": self.session,
            "region": self.region,
            "dataset_root": self.dataset_root,
            "num_frames": len(self),
            "polar_stored": self.polar is not None,
            "fingerprint": self.fingerprint,
            "npz_sha1": hashlib.sha1(data).hexdigest(),
            **{k: v for k, v in self.meta.items() if k not in ("fingerprint",)},
        }
        atomic_write_bytes(path / MAP_JSON, json.dumps(meta, indent=1, sort_keys=True).encode())
        return path

    @classmethod
    def load(cls, path: str | Path) -> LocalizationMap:
        """Read a map written by :meth:`save`; a missing, incomplete or corrupt map is a clear error."""
        path = Path(path)
        jp, npz = path / MAP_JSON, path / MAP_NPZ
        if not jp.is_file() or not npz.is_file():
            raise LocalizeError(
                f"map {path}: expected {MAP_NPZ} and {MAP_JSON} in this folder (written by Localizer.save_map); "
                f"found {sorted(p.name for p in path.iterdir()) if path.is_dir() else 'no such folder'}"
            )
        try:
            meta = json.loads(jp.read_text())
        except json.JSONDecodeError as e:
            raise LocalizeError(f"map {jp}: not valid JSON ({e})") from e
        if meta.get("format_version") != MAP_FORMAT_VERSION:
            raise LocalizeError(f"map {jp}: format_version {meta.get('format_version')}, expected {MAP_FORMAT_VERSION}")
        data = npz.read_bytes()
        if hashlib.sha1(data).hexdigest() != meta.get("npz_sha1"):
            raise LocalizeError(f"map {npz}: does not match {MAP_JSON} (sha1 differs); rebuild the map")
        with np.load(io.BytesIO(data), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        extra = {
            k: v
            for k, v in meta.items()
            if k
            not in (
                "format_version",
                "session",
                "region",
                "dataset_root",
                "num_frames",
                "polar_stored",
                "fingerprint",
                "npz_sha1",
            )
        }
        return cls(
            descriptors=arrays["descriptors"],
            positions=arrays["positions"],
            yaws=arrays["yaws"],
            frame_ids=arrays["frame_ids"],
            frames=arrays["frames"],
            session=meta["session"],
            region=meta["region"],
            dataset_root=meta["dataset_root"],
            fingerprint=meta["fingerprint"],
            polar=arrays.get("polar"),
            meta=extra,
        )


def _collate(samples: Sequence[dict]) -> dict:
    return torch.utils.data.default_collate(list(samples))


# --------------------------------------------------------------------------------------------- localizer
class Localizer:
    """A trained :class:`~bevpr.models.place_model.PlaceModel` plus a map to localize in.

    Args:
        model: the place model (put in eval mode here).
        cfg: the resolved train config the model was built from (data/datamodule parts give the input
            pipeline: image size, panorama size, LiDAR points).
        device: torch device for the forward passes.
        fingerprint: precomputed :func:`model_fingerprint` (computed when None).
    """

    def __init__(
        self, model: torch.nn.Module, cfg: Mapping, device: str | torch.device = "cpu", fingerprint: dict | None = None
    ):
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
        self.input_spec = model.input_spec
        self.is_bev, self.needs_lidar = self.input_spec.images, self.input_spec.scans
        self._fingerprint = fingerprint
        self.checkpoint_path: str | None = None
        self.map: LocalizationMap | None = None
        self._map_dataset = None

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> Localizer:
        """Rebuild the PlaceModel from the resolved config inside a training checkpoint (or a run folder).

        No Lightning and no training data are needed: the model comes from
        :func:`bevpr.models.build.build_place_model` (pretrained-weight loading switched off; the
        checkpoint's weights are loaded instead, strictly).
        """
        from bevpr.models.build import build_place_model

        cfg, state, p = load_checkpoint(path)
        build_cfg = OmegaConf.create(cfg)
        if "backbone" in build_cfg and build_cfg.backbone is not None:
            build_cfg.backbone.pretrained = False
            if "weights_path" in build_cfg.backbone:
                build_cfg.backbone.weights_path = None
        try:
            model = build_place_model(build_cfg)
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
        loc = cls(model, cfg, device=device)
        loc.checkpoint_path = str(p)
        return loc

    # ------------------------------------------------------------------ properties
    @property
    def num_sectors(self) -> int:
        return int(getattr(self.model, "num_sectors", 0))

    def descriptor_dim(self) -> int:
        """D of the model's descriptors (late fusion: the concatenation; otherwise the aggregator's)."""
        fusion = getattr(self.model, "fusion", None)
        if fusion is not None and getattr(fusion, "mode", None) == "late" and getattr(fusion, "out_dim", None):
            return int(fusion.out_dim)
        return int(getattr(self.model.aggregator, "out_dim", 0) or 0)

    def fingerprint(self) -> dict:
        if self._fingerprint is None:
            self._fingerprint = model_fingerprint(self.cfg, self.model, self.descriptor_dim())
        return self._fingerprint

    # ------------------------------------------------------------------ data
    def dataset(self, dataset_root: str | Path, session: str, region: str | None = None, sessions: dict | None = None):
        """A :class:`~bevpr.data.place_dataset.PlaceDataset` over one session's frames (of ``region``, or
        all), with the model's input pipeline (images / panorama, LiDAR) and no augmentation."""
        from bevpr.data.place_dataset import PlaceDataset, Split

        root = Path(dataset_root)
        if sessions is None or session not in sessions:
            sessions = read_dataset(root, [session])
        sess = sessions[session]
        frames = np.arange(len(sess)) if region in (None, "", "all") else np.flatnonzero(sess.regions == region)
        if len(frames) == 0:
            raise PlaceDatasetError(
                f"{root / session}: no frame with region '{region}' (regions present: {sorted(set(sess.regions))})"
            )
        split = Split(
            name=f"{session}:{region or 'all'}",
            sessions=[sess],
            session_id=np.zeros(len(frames), np.int64),
            frame=frames.astype(np.int64),
            xy=sess.xy[frames].astype(np.float64),
            yaw=sess.yaw[frames].astype(np.float64),
            is_query=np.zeros(len(frames), bool),
        )
        dm = self.cfg.get("datamodule") or {}
        data = self.cfg.get("data") or {}
        return PlaceDataset(
            split,
            image_hw=dm.get("image_size"),
            **self.input_spec.dataset_kwargs(dm.get("panorama_size")),
            panorama_elevation_deg=dm.get("panorama_elevation_deg"),
            max_points=int(data.get("max_points", 16384)),
            camera_augment=None,
            random_yaw=False,
        )

    def _loader(self, dataset, batch_size: int, num_workers: int):
        return torch.utils.data.DataLoader(
            dataset, batch_size=int(batch_size), shuffle=False, num_workers=int(num_workers), collate_fn=_collate
        )

    def _to_device(self, batch: Mapping) -> dict:
        return {k: (v.to(self.device) if torch.is_tensor(v) else v) for k, v in batch.items()}

    @staticmethod
    def as_batch(sample_or_batch: Mapping) -> dict:
        """A single sample (``images`` (V, 3, H, W) / ``panorama`` (3, Hp, Wp)) gets a batch dimension;
        a batch is returned as is."""
        b = dict(sample_or_batch)
        single = (keys.IMAGES in b and b[keys.IMAGES].dim() == 4) or (
            keys.IMAGES not in b and keys.PANORAMA in b and b[keys.PANORAMA].dim() == 3
        )
        if single:
            b = {k: (v.unsqueeze(0) if torch.is_tensor(v) else [v]) for k, v in b.items()}
        return b

    @torch.inference_mode()
    def embed(self, batch: Mapping) -> dict[str, torch.Tensor]:
        """Model outputs of a batch (no grad): ``descriptor`` (B, D) float32 and, for BEV models,
        ``polar_bev`` (B, C, R, S)."""
        out = self.model(self._to_device(self.as_batch(batch)))
        res = {"descriptor": out["descriptor"].float()}
        if "polar_bev" in out:
            res["polar_bev"] = out["polar_bev"]
        return res

    # ------------------------------------------------------------------ map
    def build_map(
        self,
        dataset_root: str | Path,
        session: str,
        region: str | None = None,
        polar: str = "auto",
        batch_size: int = 16,
        num_workers: int = 0,
        max_polar_bytes: int = 1 << 30,
    ) -> LocalizationMap:
        """Embed the frames of a database ``session`` (of ``region``, or all) into an exact FAISS
        ``IndexFlatL2`` (:class:`bevpr.evaluation.index.FlatL2Index`), keeping positions, yaws and frame
        ids, and the polar BEVs as float16 (``polar="store"``), none (``"recompute"``), or whichever
        fits ``max_polar_bytes`` (``"auto"``). Becomes this localizer's map and is returned."""
        if polar not in ("auto", "store", "recompute"):
            raise ValueError(f"build_map: polar must be 'auto', 'store' or 'recompute', got '{polar}'")
        ds = self.dataset(dataset_root, session, region)
        N = len(ds)
        store = None if (self.is_bev and polar == "auto") else (self.is_bev and polar == "store")
        descs, polars = [], []
        for batch in self._loader(ds, batch_size, num_workers):
            out = self.embed(batch)
            descs.append(out["descriptor"].cpu().numpy())
            if store is None:  # auto: decided on the first batch from the measured polar BEV size
                store = N * out["polar_bev"][0].numel() * 2 <= max_polar_bytes
            if store:
                polars.append(out["polar_bev"].to(torch.float16).cpu().numpy())
        descriptors = np.concatenate(descs).astype(np.float32)
        fp = self.fingerprint()
        if descriptors.shape[1] != fp["descriptor_dim"]:
            raise LocalizeError(
                f"build_map: the model gives {descriptors.shape[1]}-d descriptors, expected {fp['descriptor_dim']}"
            )
        sess = ds.split.sessions[0]
        self.map = LocalizationMap(
            descriptors=descriptors,
            positions=ds.split.xy.copy(),
            yaws=ds.split.yaw.copy(),
            frame_ids=np.array([f.frame_id for f in (sess.frames[i] for i in ds.split.frame)], np.int64),
            frames=ds.split.frame.copy(),
            session=session,
            region=region,
            dataset_root=str(Path(dataset_root).resolve()),
            fingerprint=fp,
            polar=np.concatenate(polars) if store else None,
            meta={"checkpoint": self.checkpoint_path},
        )
        self._map_dataset = ds
        log.info(
            "map: %d frames of %s/%s (region %s), D=%d, polar BEVs %s",
            N,
            dataset_root,
            session,
            region,
            descriptors.shape[1],
            "stored (float16)" if store else ("recomputed for the top-1" if self.is_bev else "not needed"),
        )
        return self.map

    def save_map(self, path: str | Path) -> Path:
        if self.map is None:
            raise LocalizeError("save_map: no map; call build_map first")
        return self.map.save(path)

    def check_map(self, m: LocalizationMap, source: str = "map") -> None:
        """Refuse a map built with a different model or input pipeline (fingerprint mismatch)."""
        mine = self.fingerprint()
        theirs = m.fingerprint or {}
        diffs = [f"{k}: map {theirs.get(k)!r} vs model {v!r}" for k, v in mine.items() if theirs.get(k) != v]
        if m.descriptors.shape[1] != mine["descriptor_dim"]:
            diffs.append(f"descriptor array width: map {m.descriptors.shape[1]} vs model {mine['descriptor_dim']}")
        if diffs:
            ck = m.meta.get("checkpoint")
            raise MapMismatchError(
                f"{source} was built with a different model than this localizer's "
                f"({self.checkpoint_path or 'given model'}); differences: {'; '.join(diffs)}. "
                f"Rebuild the map with this checkpoint" + (f" (map built from {ck})" if ck else "")
            )

    def load_map(self, path: str | Path) -> LocalizationMap:
        """Load a saved map after checking its model fingerprint against this localizer's model."""
        m = LocalizationMap.load(path)
        self.check_map(m, f"map {path}")
        self.map = m
        self._map_dataset = None
        return m

    # ------------------------------------------------------------------ localize
    def _map_polar(self, rows: np.ndarray) -> torch.Tensor:
        """Polar BEVs (len(rows), C, R, S) of map rows: stored ones, or re-embedded from the dataset."""
        m = self.map
        if m.polar is not None:
            return torch.from_numpy(np.ascontiguousarray(m.polar[rows])).to(self.device).float()
        if self._map_dataset is None:
            try:
                self._map_dataset = self.dataset(m.dataset_root, m.session, m.region)
            except Exception as e:  # noqa: BLE001
                raise LocalizeError(
                    f"the map keeps no polar BEVs (built with polar='recompute') and its dataset "
                    f"{m.dataset_root}/{m.session} cannot be read to recompute them: {e}"
                ) from e
            if len(self._map_dataset) != len(m) or not np.array_equal(self._map_dataset.split.frame, m.frames):
                raise LocalizeError(f"the map's dataset {m.dataset_root}/{m.session} changed since the map was built")
        uniq, inv = np.unique(rows, return_inverse=True)
        batch = _collate([self._map_dataset[int(r)] for r in uniq])
        return self.embed(batch)["polar_bev"].float()[torch.as_tensor(inv, device=self.device)]

    def localize(self, sample_or_batch: Mapping, top_k: int = 5) -> list[LocalizationResult]:
        """Localize a sample or a batch (DESIGN.md batch keys) in the map -> one result per query."""
        if self.map is None:
            raise LocalizeError("localize: no map; call build_map or load_map first")
        out = self.embed(sample_or_batch)
        return self.localize_embedded(out["descriptor"], out.get("polar_bev"), top_k)

    def localize_embedded(
        self, descriptor: torch.Tensor, polar_bev: torch.Tensor | None = None, top_k: int = 5
    ) -> list[LocalizationResult]:
        """As :meth:`localize`, from already computed descriptors (B, D) and polar BEVs (B, C, R, S)."""
        from bevpr.models.yaw import estimate_yaw

        m = self.map
        q = descriptor.detach().float().cpu().numpy()
        if q.shape[1] != m.descriptors.shape[1]:
            raise MapMismatchError(f"query descriptors have dimension {q.shape[1]}, the map {m.descriptors.shape[1]}")
        dist, idx = m.index.search(q, top_k)
        top1 = idx[:, 0]
        rel = None
        if polar_bev is not None and self.is_bev:
            ref = self._map_polar(top1)
            with torch.inference_mode():
                rel = estimate_yaw(polar_bev.float().to(self.device), ref).cpu().numpy().astype(np.float64)
        results = []
        for b in range(len(q)):
            r1 = int(top1[b])
            db_yaw = float(m.yaws[r1])
            heading = None if rel is None else float(wrap_to_pi(db_yaw + rel[b]))
            results.append(
                LocalizationResult(
                    db_indices=idx[b].copy(),
                    db_frame_ids=m.frame_ids[idx[b]].copy(),
                    distances=dist[b].copy(),
                    position=(float(m.positions[r1, 0]), float(m.positions[r1, 1])),
                    heading=heading,
                    relative_yaw=None if rel is None else float(rel[b]),
                    db_yaw=db_yaw,
                )
            )
        return results

    def localize_session(
        self,
        dataset_root: str | Path,
        session: str,
        region: str | None = None,
        top_k: int = 5,
        batch_size: int = 16,
        num_workers: int = 0,
    ) -> tuple[list[LocalizationResult], object]:
        """Localize every frame of a query session (of ``region``) -> (results, its PlaceDataset)."""
        ds = self.dataset(dataset_root, session, region)
        results: list[LocalizationResult] = []
        for batch in self._loader(ds, batch_size, num_workers):
            out = self.embed(batch)
            results += self.localize_embedded(out["descriptor"], out.get("polar_bev"), top_k)
        return results, ds


# --------------------------------------------------------------------------------------------- report
def errors(results: Sequence[LocalizationResult], xy: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position errors (M,) metres and heading errors (M,) degrees in [0, 180] (NaN without a heading
    or a ground-truth pose)."""
    est = np.array([r.position for r in results], np.float64).reshape(-1, 2)
    pos_err = np.linalg.norm(est - np.asarray(xy, np.float64).reshape(-1, 2), axis=1)
    head = np.array([np.nan if r.heading is None else r.heading for r in results], np.float64)
    head_err = np.abs(np.degrees(wrap_to_pi(head - np.asarray(yaw, np.float64))))
    return pos_err, head_err


def summarize(pos_err: np.ndarray, head_err: np.ndarray, radius: float = 2.0) -> dict:
    """Median position / heading errors, share within ``radius``; headings also over the queries within it."""
    ok = np.isfinite(pos_err)
    within = ok & (pos_err <= radius)
    med = lambda a: float(np.median(a)) if len(a) else math.nan  # noqa: E731
    h = head_err[np.isfinite(head_err)]
    hw = head_err[within & np.isfinite(head_err)]
    return {
        "queries": int(len(pos_err)),
        "with_ground_truth": int(ok.sum()),
        "median_position_error_m": med(pos_err[ok]),
        f"share_within_{radius:g}m": float(within.sum() / max(int(ok.sum()), 1)),
        "median_heading_error_deg": med(h),
        f"median_heading_error_deg_within_{radius:g}m": med(hw),
        "radius_m": float(radius),
    }


def write_results_csv(
    path: str | Path,
    results: Sequence[LocalizationResult],
    dataset,
    pos_err: np.ndarray,
    head_err: np.ndarray,
    radius: float,
) -> Path:
    """One row per query: ids, ground truth, top-k, estimate and errors; written atomically."""
    import csv

    split = dataset.split
    sess = split.sessions[0]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(
        [
            "query_id",
            "session",
            "frame_id",
            "timestamp_us",
            "gt_x",
            "gt_y",
            "gt_yaw_deg",
            "top_k_db_frame_ids",
            "top_k_desc_dist",
            "est_x",
            "est_y",
            "est_yaw_deg",
            "relative_yaw_deg",
            "db_yaw_deg",
            "position_error_m",
            "heading_error_deg",
            f"within_{radius:g}m",
        ]
    )
    fmt = lambda v: "" if v is None or not np.isfinite(v) else f"{v:.4f}"  # noqa: E731
    for i, r in enumerate(results):
        f = int(split.frame[i])
        w.writerow(
            [
                i,
                sess.name,
                sess.frames[f].frame_id,
                int(sess.timestamps_us[f]),
                fmt(split.xy[i, 0]),
                fmt(split.xy[i, 1]),
                fmt(math.degrees(split.yaw[i])),
                " ".join(str(int(v)) for v in r.db_frame_ids),
                " ".join(f"{v:.5f}" for v in r.distances),
                fmt(r.position[0]),
                fmt(r.position[1]),
                "" if r.heading is None else fmt(math.degrees(r.heading)),
                "" if r.relative_yaw is None else fmt(math.degrees(r.relative_yaw)),
                fmt(math.degrees(r.db_yaw)),
                fmt(pos_err[i]),
                fmt(head_err[i]),
                int(bool(np.isfinite(pos_err[i]) and pos_err[i] <= radius)),
            ]
        )
    atomic_write_bytes(path, buf.getvalue().encode())
    return Path(path)


def _resolve_root(root, cfg: dict, data_override: Mapping | None) -> Path:
    if root not in (None, "", "null"):
        return Path(str(root))
    from bevpr.data.datamodule import resolve_dataset_root

    data = OmegaConf.merge(OmegaConf.create(cfg.get("data") or {}), OmegaConf.create(dict(data_override or {})))
    return resolve_dataset_root(OmegaConf.to_container(data, resolve=True))


def run_localization(cfg: DictConfig) -> dict:
    """The CLI's work, from a composed ``localize`` config; returns the summary."""
    loc = Localizer.from_checkpoint(cfg.checkpoint, device=cfg.device)
    data_node = cfg.get("data")
    data_override = OmegaConf.to_container(data_node, resolve=True) if OmegaConf.is_config(data_node) else {}
    map_root = _resolve_root(cfg.map.root, loc.cfg, data_override)
    query_root = _resolve_root(cfg.query.root, loc.cfg, data_override) if cfg.query.get("root") else map_root
    out_dir = Path(cfg.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    map_path = cfg.map.get("path")
    reused = False
    if map_path and (Path(map_path) / MAP_JSON).is_file() and not cfg.map.get("rebuild", False):
        m = loc.load_map(map_path)
        if m.session != cfg.map.session or (m.region or None) != (cfg.map.region or None):
            raise LocalizeError(
                f"map {map_path} holds session '{m.session}' region '{m.region}', not map.session={cfg.map.session} "
                f"map.region={cfg.map.region}; set map.rebuild=true or another map.path"
            )
        reused = True
    else:
        loc.build_map(
            map_root,
            cfg.map.session,
            cfg.map.region,
            polar=cfg.map.polar,
            batch_size=cfg.batch_size,
            num_workers=cfg.num_workers,
        )
        if map_path:
            loc.save_map(map_path)
    results, ds = loc.localize_session(
        query_root,
        cfg.query.session,
        cfg.query.region,
        top_k=cfg.top_k,
        batch_size=cfg.batch_size,
        num_workers=cfg.num_workers,
    )
    pos_err, head_err = errors(results, ds.split.xy, ds.split.yaw)
    radius = float(cfg.success_radius)
    csv_path = write_results_csv(out_dir / "localize.csv", results, ds, pos_err, head_err, radius)
    summary = summarize(pos_err, head_err, radius)
    summary.update(
        {
            "checkpoint": loc.checkpoint_path,
            "map_session": cfg.map.session,
            "map_region": cfg.map.region,
            "map_frames": len(loc.map),
            "map_reused": reused,
            "query_session": cfg.query.session,
            "query_region": cfg.query.region,
            "csv": str(csv_path),
        }
    )
    atomic_write_bytes(out_dir / "localize_summary.json", json.dumps(summary, indent=1).encode())
    w = f"{radius:g}m"
    print(
        f"localized {summary['queries']} queries of {cfg.query.session} in a map of {len(loc.map)} frames of "
        f"{cfg.map.session}: median position error {summary['median_position_error_m']:.2f} m, "
        f"within {w}: {100 * summary[f'share_within_{w}']:.1f}%, median heading error "
        f"{summary['median_heading_error_deg']:.2f} deg (within {w}: "
        f"{summary[f'median_heading_error_deg_within_{w}']:.2f} deg); per-query results in {csv_path}"
    )
    return summary


@hydra.main(version_base="1.3", config_path="../../conf", config_name="localize")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_localization(cfg)


if __name__ == "__main__":
    main()
