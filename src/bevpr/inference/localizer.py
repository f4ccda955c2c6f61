"""The :class:`Localizer`: a trained PlaceModel plus a map; retrieval, position and heading.

Python API (no Lightning, no training data needed)::

    from bevpr.inference import Localizer
    loc = Localizer.from_checkpoint("outputs/train/.../checkpoints/best.ckpt")   # or the run folder
    loc.build_map(dataset_root, "db", region="test")      # embeds the database session
    loc.save_map("maps/db_test")                          # maps/db_test/{map.npz,map.json}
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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from bevpr.data import keys
from bevpr.data.format import PlaceDatasetError, read_dataset
from bevpr.geometry.transforms import wrap_angle
from bevpr.inference.checkpoint import LoadedModel, descriptor_dim, load_place_model, model_fingerprint
from bevpr.inference.errors import LocalizeError, MapMismatchError
from bevpr.inference.map import LocalizationMap

log = logging.getLogger(__name__)


@dataclass
class LocalizationResult:
    """One query's answer.

    Attributes:
        db_indices: (k,) rows of the map, best first.
        db_frame_ids: (k,) frame ids of those database frames (the session's ``frame_id``).
        distances: (k,) descriptor (Euclidean) distances.
        position: (x, y) metres in the map frame.
        heading: radians in (-pi, pi], CCW from map +x; None for panorama models.
        relative_yaw: radians, the query rig's yaw relative to the top-1 database frame; None for
            panorama models.
        db_yaw: radians, the top-1 database frame's yaw.
    """

    db_indices: np.ndarray
    db_frame_ids: np.ndarray
    distances: np.ndarray
    position: tuple[float, float]
    heading: float | None
    relative_yaw: float | None
    db_yaw: float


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
    """

    def __init__(
        self, model: torch.nn.Module, cfg: Mapping, device: str | torch.device = "cpu", fingerprint: dict | None = None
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

    @classmethod
    def from_checkpoint(cls, path: str | Path, device: str | torch.device = "cpu") -> Localizer:
        """The localizer of a training checkpoint or run folder (:func:`~bevpr.inference.checkpoint.load_place_model`)."""
        loaded: LoadedModel = load_place_model(path)
        loc = cls(loaded.model, loaded.cfg, device=device)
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
        """Embed the frames of a database ``session`` (of ``region``, or all), keeping positions, yaws,
        frame ids and the polar BEVs as float16 (``polar="store"``), none (``"recompute"``), or whichever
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
        m = LocalizationMap(
            descriptors=descriptors,
            positions=ds.split.xy.copy(),
            yaws=ds.split.yaw.copy(),
            frame_ids=np.array([sess.frames[i].frame_id for i in ds.split.frame], np.int64),
            frames=ds.split.frame.copy(),
            session=session,
            region=region,
            dataset_root=str(Path(dataset_root).resolve()),
            fingerprint=fp,
            polar=np.concatenate(polars) if store else None,
            meta={"checkpoint": self.checkpoint_path},
        )
        m.validate(f"map of {dataset_root}/{session}")
        self.map, self._map_dataset = m, ds
        log.info("map: %d frames of %s/%s (region %s), D=%d", N, dataset_root, session, region, descriptors.shape[1])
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
            results.append(
                LocalizationResult(
                    db_indices=idx[b].copy(),
                    db_frame_ids=m.frame_ids[idx[b]].copy(),
                    distances=dist[b].copy(),
                    position=(float(m.positions[r1, 0]), float(m.positions[r1, 1])),
                    heading=None if rel is None else float(wrap_angle(db_yaw + rel[b])),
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
