"""The :class:`Localizer`: a trained PlaceModel plus a map; retrieval, position and heading.

Python API (no Lightning, no training data needed)::

    from bevpr.inference import Localizer
    loc = Localizer.from_checkpoint("outputs/train/.../checkpoints/best.ckpt")   # or the run folder
    loc.build_map(dataset_root, "db", region="test")      # embeds the database session
    loc.save_map("maps/db_test")                          # maps/db_test/map.json (+ index, places, BEVs)
    results = loc.localize(batch)                         # a sample or a batch (batch keys, docs/design.md)
    results[0].position, results[0].heading               # map position (x, y) m; heading rad

Heading: yaw is radians counter-clockwise from map +x. For BEV models the query's heading is
``yaw_db[top1] + estimate_yaw(query_polar, db_polar[top1])``, wrapped to (-pi, pi]:
:func:`bevpr.models.yaw.estimate_yaw` returns the yaw of the query rig *relative to the reference*,
the same sign as the training target ``yaw_query - yaw_reference``. Panorama models give no heading.

Polar BEVs of the map (``polar=`` of :meth:`Localizer.build_map`): ``"store"`` keeps them for every
database frame as float16 (C x R x S x 2 bytes a frame); ``"recompute"`` keeps none and re-embeds only
the candidates from the dataset; ``"auto"`` stores when the total is at most ``max_polar_bytes``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch

from bevpr.data import keys
from bevpr.data.format import PlaceDatasetError, read_dataset
from bevpr.errors import ConfigError
from bevpr.geometry.transforms import wrap_angle
from bevpr.inference.batch import as_batch, check_batch
from bevpr.inference.checkpoint import LoadedModel, descriptor_dim, load_place_model, model_fingerprint
from bevpr.inference.errors import LocalizeError, MapMismatchError
from bevpr.inference.forward import embed_outputs
from bevpr.inference.index import IndexSpec
from bevpr.inference.lidar_bev import lidar_bev
from bevpr.inference.map import LocalizationMap
from bevpr.inference.pose import PoseConfig, compose_map_pose, estimate_relative_pose, fuse_candidates
from bevpr.inference.result import LocalizationResult
from bevpr.inference.rows import RowReader

log = logging.getLogger(__name__)
DEFAULT_POSE = PoseConfig()


def _collate(samples: Sequence[dict]) -> dict:
    return torch.utils.data.default_collate(list(samples))


class Localizer:
    """A trained :class:`~bevpr.models.place_model.PlaceModel` plus a map to localize in.

    Args:
        model: the place model (put in eval mode here).
        cfg: the resolved train config the model was built from (its data / datamodule parts give the
            input pipeline: image size, panorama size, LiDAR points).
        device: torch device for the forward passes.
        fingerprint: precomputed :func:`~bevpr.inference.checkpoint.model_fingerprint` (computed when None).
        pose: metric pose estimation from the BEV (BEV models); None: the map frame's position and the
            polar-correlation heading only.
        rerank: order the top-k candidates by their BEV correlation peak (with ``pose``).
        confidence: a fitted :class:`~bevpr.inference.confidence.ConfidenceModel`, or None.
    """

    _NO_SCAN = (
        "pose.bev_source=lidar: this model takes no LiDAR input, so its batches carry no scan; "
        "use pose.bev_source=image, or a model trained with fusion=lidar / fusion=late"
    )

    def __init__(
        self,
        model: torch.nn.Module,
        cfg: Mapping,
        device: str | torch.device = "cpu",
        fingerprint: dict | None = None,
        pose: PoseConfig | None = DEFAULT_POSE,
        rerank: bool = True,
        confidence=None,
    ):
        from omegaconf import DictConfig, OmegaConf

        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self.cfg = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
        self.input_spec = model.input_spec  # what the data must provide (bevpr.data.inputs.InputSpec)
        self.is_bev, self.needs_lidar = self.input_spec.images, self.input_spec.scans
        self._fingerprint = fingerprint
        self.checkpoint_path: str | None = None
        self.map: LocalizationMap | None = None
        self._map_dataset = None
        self.pose = pose  # checked by the setter (None for panorama models)
        self.rerank = bool(rerank)
        self.confidence = confidence
        self._bev_reader: RowReader | None = None  # reads the candidates' BEVs without mapping the file
        self._pose_encoders: dict[int, torch.nn.Module] = {}  # pose.bev_grid_size -> encoder at that grid
        enc = getattr(model, "encoder", None)
        self.bev_range = float(getattr(enc, "bev_range", (self.cfg.get("data") or {}).get("bev_range", 0.0)) or 0.0)

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu", **kwargs) -> Localizer:
        """The localizer of a training checkpoint or run folder (:func:`~bevpr.inference.checkpoint.load_place_model`);
        ``kwargs`` go to the constructor (``pose``, ``rerank``, ``confidence``)."""
        loaded: LoadedModel = load_place_model(path)
        loc = cls(loaded.model, loaded.cfg, device=device, **kwargs)
        loc.checkpoint_path = str(loaded.path)
        return loc

    # ------------------------------------------------------------------ properties
    @property
    def num_sectors(self) -> int:
        return int(getattr(self.model, "num_sectors", 0))

    def descriptor_dim(self) -> int:
        return descriptor_dim(self.model)

    def fingerprint(self) -> dict:
        if self._fingerprint is None:
            self._fingerprint = model_fingerprint(self.cfg, self.model, self.descriptor_dim())
        return self._fingerprint

    # ------------------------------------------------------------------ data
    def datamodule(self, dataset_root: str | Path):
        """The training's :class:`~bevpr.data.datamodule.PlaceDataModule` input pipeline over ``dataset_root``."""
        from bevpr.data.datamodule import PlaceDataModule

        dm = self.cfg.get("datamodule") or {}
        return PlaceDataModule(
            data=self.cfg.get("data") or {},
            **self.input_spec.datamodule_kwargs(),
            image_size=dm.get("image_size"),
            panorama_size=dm.get("panorama_size"),
            panorama_elevation_deg=dm.get("panorama_elevation_deg"),
            root=str(dataset_root),
        )

    def dataset(self, dataset_root: str | Path, session: str, region: str | None = None):
        """A :class:`~bevpr.data.place_dataset.PlaceDataset` over one session's frames (of ``region``, or
        all) with the model's input pipeline and no augmentation."""
        from bevpr.data.place_dataset import make_split

        root = Path(dataset_root)
        sess = read_dataset(root, [session])[session]
        split = make_split(f"{session}:{region or 'all'}", [(sess, region, False)])
        if len(split) == 0:
            raise PlaceDatasetError(
                f"{root / session}: no frame with region '{region}' (regions present: {sorted(set(sess.regions))})"
            )
        return self.datamodule(root).dataset(split, train=False)

    def _loader(self, dataset, batch_size: int, num_workers: int):
        return torch.utils.data.DataLoader(
            dataset, batch_size=int(batch_size), shuffle=False, num_workers=int(num_workers), collate_fn=_collate
        )

    @property
    def pose_grid_size(self) -> int | None:
        """Cells per side of the Cartesian BEVs that poses are estimated on (and the map stores):
        ``pose.bev_grid_size``, or the encoder's grid; None without pose estimation or a BEV grid."""
        if self.pose is None:
            return None
        return self.pose.bev_grid_size or getattr(getattr(self.model, "encoder", None), "grid_size", None)

    @property
    def pose(self) -> PoseConfig | None:
        """Metric pose settings (None: retrieval only; always None for models without a BEV)."""
        return self._pose

    @pose.setter
    def pose(self, value: PoseConfig | None) -> None:
        value = value if self.is_bev else None
        if value is not None and value.bev_source == "lidar" and not self.needs_lidar:
            raise ConfigError(self._NO_SCAN)
        self._pose = value

    @property
    def pose_bev_source(self) -> str | None:
        """``pose.bev_source`` (``image`` or ``lidar``), None without pose estimation."""
        return None if self.pose is None else self.pose.bev_source

    def pose_bev_encoder(self) -> torch.nn.Module | None:
        """The encoder at ``pose.bev_grid_size`` sharing the model's weights, or None (the model's own BEV)."""
        g = None if self.pose is None or self.pose.bev_source == "lidar" else self.pose.bev_grid_size
        enc = getattr(self.model, "encoder", None)
        if g is None or g == getattr(enc, "grid_size", None):
            return None
        if int(g) != g or g <= 0:
            raise ConfigError(f"pose.bev_grid_size: expected a positive integer (cells per side) or null, got {g!r}")
        if g not in self._pose_encoders:
            at_grid = getattr(enc, "at_grid", None)
            if at_grid is None:
                raise ConfigError(
                    f"pose.bev_grid_size={g}: the {type(enc).__name__} encoder's weights depend on its "
                    f"{getattr(enc, 'grid_size', '?')}-cell grid (one learned query per cell), so it cannot "
                    "render another grid; use pose.bev_grid_size=null, or a vanilla-encoder model"
                )
            self._pose_encoders[g] = at_grid(int(g)).to(self.device).eval()
        return self._pose_encoders[g]

    def _to_device(self, batch: Mapping) -> dict:
        return {k: (v.to(self.device) if torch.is_tensor(v) else v) for k, v in batch.items()}

    as_batch = staticmethod(as_batch)

    @torch.inference_mode()
    def embed(self, batch: Mapping, want_bev: bool | None = None) -> dict[str, torch.Tensor]:
        """Model outputs of a batch (no grad): ``descriptor`` (B, D) float32 and, for BEV models,
        ``polar_bev`` (B, C, R, S) and (with ``want_bev``, default: when estimating poses) ``bev``
        (B, C, X, Y), the Cartesian BEV."""
        want_bev = self.pose is not None if want_bev is None else want_bev
        batch = self.as_batch(batch)
        check_batch(batch, self.is_bev, self.needs_lidar)
        from_scan = want_bev and self.pose_bev_source == "lidar"  # the pose setter checked the model has scans
        bev_encoder = self.pose_bev_encoder() if want_bev and not from_scan else None
        batch = self._to_device(batch)
        out = embed_outputs(self.model, batch, want_bev=want_bev and not from_scan, bev_encoder=bev_encoder)
        res = {"descriptor": out["descriptor"].float()}
        for k in ("polar_bev", "bev"):
            if k in out:
                res[k] = out[k]
        if from_scan:
            res["bev"] = lidar_bev(
                batch[keys.POINTS], batch.get(keys.POINTS_VALID), self.bev_range, self.pose_grid_size
            )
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
        bev_dims: int = 8,
        index: IndexSpec | None = None,
        path: str | Path | None = None,
    ) -> LocalizationMap:
        """Embed the frames of a database ``session`` (of ``region``, or all); the map becomes this
        localizer's and is returned (:func:`bevpr.inference.map_builder.build_map`). BEV models with
        ``pose`` keep ``bev_dims``-channel Cartesian BEVs; ``polar`` chooses whether polar BEVs are kept
        for the retrieval-only heading (``store`` | ``recompute`` | ``auto``: store when the total is at
        most ``max_polar_bytes``). ``index``: the search index (None: exact flat); ``path``: stream the map
        to this folder as it is built (bounded memory; the way to build large maps) and use it from there."""
        from bevpr.inference.map_builder import build_map

        if self.pose is not None and polar == "auto":
            polar = "recompute"  # metric pose uses the Cartesian BEVs; polar ones only on demand
        m, ds = build_map(
            self,
            dataset_root,
            session,
            region,
            polar,
            batch_size,
            num_workers,
            max_polar_bytes,
            bev_dims=bev_dims,
            index=index,
            path=path,
            progress=path is not None,
        )
        self.map, self._map_dataset = m, ds
        return m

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
        grid = self.pose_grid_size
        built = m.meta.get("pose_bev_source", "image")  # maps from before the setting are of the image BEV
        if not diffs and m.bev is not None and self.pose is not None and built != self.pose_bev_source:
            raise MapMismatchError(
                f"{source} keeps pose BEVs of pose.bev_source={built} but this localizer estimates poses with "
                f"pose.bev_source={self.pose_bev_source}; rebuild the map with this setting (map.rebuild=true) "
                f"or set pose.bev_source={built}"
            )
        if not diffs and m.bev is not None and grid is not None and m.bev.shape[-1] != grid:
            raise MapMismatchError(
                f"{source} keeps {m.bev.shape[-2]} x {m.bev.shape[-1]}-cell BEVs but this localizer estimates "
                f"poses on {grid} x {grid} cells (pose.bev_grid_size={self.pose.bev_grid_size}); rebuild the "
                f"map with this setting (map.rebuild=true) or set pose.bev_grid_size={m.bev.shape[-1]}"
            )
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
        self.map, self._map_dataset = m, None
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
        """Localize a sample or a batch (batch keys) in the map -> one result per query."""
        if self.map is None:
            raise LocalizeError("localize: no map; call build_map or load_map first")
        t0 = time.perf_counter()
        out = self.embed(sample_or_batch)
        t_desc = time.perf_counter() - t0
        return self.localize_embedded(out["descriptor"], out.get("polar_bev"), top_k, bev=out.get("bev"), t_desc=t_desc)

    def _check_queries(self, q: np.ndarray) -> None:
        m = self.map
        if q.ndim != 2 or q.shape[1] != m.descriptors.shape[1]:
            raise MapMismatchError(
                f"query descriptors have shape {tuple(q.shape)}, the map's are {m.descriptors.shape[1]}-d "
                f"(map of {m.dataset_root}/{m.session}, built with {m.meta.get('checkpoint')})"
            )
        bad = np.flatnonzero(~np.isfinite(q).all(axis=1))
        if len(bad):
            raise LocalizeError(f"localize: non-finite query descriptors in batch rows {bad[:5].tolist()} (NaN input?)")

    def _metric_poses(self, bev: torch.Tensor, idx: np.ndarray) -> dict:
        """Per candidate (B, k) map poses from the Cartesian BEVs (:mod:`bevpr.inference.pose`)."""
        m = self.map
        if m.bev is None:
            raise LocalizeError(
                f"map of {m.dataset_root}/{m.session} keeps no Cartesian BEVs (built without pose estimation); "
                "rebuild it (map.rebuild=true) or localize with pose=none"
            )
        B, k = idx.shape
        rows = idx.reshape(-1)
        qb = m.bev_projection.project(bev.float().cpu())
        if self._bev_reader is None or self._bev_reader.arr is not m.bev:  # the map's BEVs may be a memmap
            self._bev_reader = RowReader(m.bev)
        ref = torch.from_numpy(self._bev_reader(rows)).float()
        rel = estimate_relative_pose(qb.repeat_interleave(k, 0), ref, self.bev_range, self.num_sectors, self.pose)
        t = rel.translation * np.asarray(self.pose.translation_gain, np.float64)
        xy, yaw = compose_map_pose(m.positions[rows], m.yaws[rows], rel.yaw, t)
        return {
            "x": xy[:, 0].reshape(B, k),
            "y": xy[:, 1].reshape(B, k),
            "yaw": yaw.reshape(B, k),
            "relative_yaw": rel.yaw.reshape(B, k),
            "peak": rel.peak.reshape(B, k),
            "sharpness": rel.sharpness.reshape(B, k),
            "yaw_ratio": rel.yaw_peak_ratio.reshape(B, k),
        }

    def localize_embedded(
        self,
        descriptor: torch.Tensor,
        polar_bev: torch.Tensor | None = None,
        top_k: int = 5,
        bev: torch.Tensor | None = None,
        t_desc: float = float("nan"),
    ) -> list[LocalizationResult]:
        """As :meth:`localize`, from already computed descriptors (B, D), polar BEVs (B, C, R, S) and
        Cartesian BEVs (B, C, X, Y); ``t_desc``: seconds the descriptors took (for the timings)."""
        from bevpr.models.yaw import estimate_yaw

        m = self.map
        q = descriptor.detach().float().cpu().numpy()
        self._check_queries(q)
        B = len(q)
        t0 = time.perf_counter()
        dist, idx = m.index.search(q, top_k)
        t1 = time.perf_counter()
        cand, rank, rel = None, np.zeros(B, np.int64), None
        if self.pose is not None and bev is not None:
            cand = self._metric_poses(bev, idx)
            if self.rerank:
                rank = cand["peak"].argmax(axis=1)
            if self.pose.fuse_radius_m > 0:
                fx, fy, fyaw = fuse_candidates(
                    cand["x"], cand["y"], cand["yaw"], cand["peak"], rank, self.pose.fuse_radius_m, self.pose.fuse_beta
                )
        elif polar_bev is not None and self.is_bev:
            ref = self._map_polar(idx[:, 0])
            with torch.inference_mode():
                rel = estimate_yaw(polar_bev.float().to(self.device), ref).cpu().numpy().astype(np.float64)
        t2 = time.perf_counter()
        ms = {"descriptor": 1e3 * t_desc / B, "retrieval": 1e3 * (t1 - t0) / B, "pose": 1e3 * (t2 - t1) / B}
        results = []
        for b in range(B):  # assembling result objects only; all numerics above are batched
            r = int(rank[b])
            row = int(idx[b, r])
            c = None if cand is None else {key: v[b].copy() for key, v in cand.items()}
            if c is not None:
                position, heading, relative = (
                    (float(c["x"][r]), float(c["y"][r]))
                    if self.pose.fuse_radius_m <= 0
                    else (float(fx[b]), float(fy[b])),
                    float(c["yaw"][r]) if self.pose.fuse_radius_m <= 0 else float(fyaw[b]),
                    float(c["relative_yaw"][r]),
                )
            else:
                position = (float(m.positions[row, 0]), float(m.positions[row, 1]))
                relative = None if rel is None else float(rel[b])
                heading = None if rel is None else float(wrap_angle(m.yaws[row] + rel[b]))
            results.append(
                LocalizationResult(
                    db_indices=idx[b].copy(),
                    db_frame_ids=m.frame_ids[idx[b]].copy(),
                    distances=dist[b].copy(),
                    position=position,
                    heading=heading,
                    relative_yaw=relative,
                    db_yaw=float(m.yaws[row]),
                    map_rank=r,
                    candidates=c,
                    timings_ms=dict(ms),
                )
            )
        if self.confidence is not None:
            conf = self.confidence.predict(results)
            for res, p in zip(results, conf):
                res.confidence = float(p)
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
        if self.map is None:
            raise LocalizeError("localize_session: no map; call build_map or load_map first")
        ds = self.dataset(dataset_root, session, region)
        results: list[LocalizationResult] = []
        for batch in self._loader(ds, batch_size, num_workers):
            results += self.localize(batch, top_k)
        return results, ds
