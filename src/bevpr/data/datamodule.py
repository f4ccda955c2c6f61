"""LightningDataModule over the place-dataset format (docs/design.md, "Splits").

- train: train-region frames of ``data.train_sessions``; positives within ``positive_radius``
  (KD-tree, once), batches of positive pairs (:class:`PositivePairBatchSampler`), augmentation on.
- val: val-region frames of ``data.val.database`` (database) and ``data.val.queries`` (queries), for
  checkpoint selection (on the first query session).
- test: test-region frames of ``data.test.database`` / ``data.test.queries``; used only by ``test``.
  Each query session is evaluated on its own against the database; the first is the main one.

A stage reads only the sessions it uses (``fit``: train sessions and val; ``test``: the test database and
queries), so benchmarking held-out sessions never renders or reads the training world's others.

Evaluation loaders iterate over one :class:`Split` (database frames first, then queries); the
recall callback sorts descriptors back by ``batch["index"]``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf
from torch.utils.data import DataLoader, DistributedSampler

from bevpr.data.augment import CameraAugment
from bevpr.data.format import PlaceDatasetError, read_dataset
from bevpr.data.place_dataset import PlaceDataset, Split, eval_split, positives_within, train_split
from bevpr.data.rig_augment import RigAugment
from bevpr.data.sampler import PositivePairBatchSampler

log = logging.getLogger(__name__)


def resolve_dataset_root(
    data: dict, sessions: Sequence[str] | None = None, regions: Sequence[str] | None = None
) -> Path:
    """Dataset root for a data config: the synthetic world is generated on first use (only the named
    sessions / regions where the generator renders lazily); any other dataset must have been prepared
    (``python -m bevpr.prepare data=<name>``)."""
    if data.get("name") == "synthetic":
        import inspect

        from bevpr.data.synthetic import ensure_synthetic

        cfg = OmegaConf.create(data) if not isinstance(data, DictConfig) else data
        params = inspect.signature(ensure_synthetic).parameters
        kw = {k: list(v) for k, v in (("sessions", sessions), ("regions", regions)) if v is not None and k in params}
        return Path(ensure_synthetic(cfg, **kw))
    root = Path(str(data["root"]))
    if not (root / "dataset.json").is_file():
        raise PlaceDatasetError(
            f"{root}: no prepared dataset here (dataset.json missing); run "
            f"`python -m bevpr.prepare data={data.get('name', '<name>')}` first, or set data.root"
        )
    return root


def known_sessions(data: dict, root: Path | None = None) -> list[str]:
    """The session names a data config can use: the synthetic world's ``data.world.sessions`` (and
    ``extra_queries``), or a prepared dataset's manifest."""
    if data.get("name") == "synthetic":
        from bevpr.data.synthetic import synthetic_config

        return list(synthetic_config(data)["world"]["sessions"])
    from bevpr.data.format import read_dataset_manifest

    return list(read_dataset_manifest(root if root is not None else Path(str(data["root"])))["sessions"])


def eval_spec(data: dict, part: str) -> tuple[str, list[str]]:
    """(database session, query sessions) of ``data.<part>`` (val / test); ``queries`` may be one name."""
    spec = data.get(part) or {}
    db, queries = spec.get("database"), spec.get("queries")
    if isinstance(queries, str):
        queries = [queries]
    if not db or not queries:
        raise PlaceDatasetError(
            f"data.{part} must name a database session and a list of query sessions, e.g. "
            f"{{database: db, queries: [query]}}; got {spec}"
        )
    return str(db), [str(q) for q in queries]


def check_sessions(data: dict, part: str, known: Sequence[str]) -> None:
    """Clear error for a session of ``data.<part>`` that the dataset does not have."""
    db, queries = eval_spec(data, part)
    for key, names in ((f"data.{part}.database", [db]), (f"data.{part}.queries", queries)):
        for n in names:
            if n not in known:
                raise PlaceDatasetError(f"{key}: unknown session '{n}'; the dataset's sessions are {list(known)}")


def _worker_init(_):
    torch.set_num_threads(1)
    try:
        import cv2

        cv2.setNumThreads(0)
    except Exception:  # noqa: BLE001
        pass


class PlaceDataModule(L.LightningDataModule):
    """Args:
    data: the data config (dict): root, train_sessions, val/test {database, queries}, radii, max_points.
    batch_size: training frames per batch (pairs of positives; even).
    eval_batch_size: frames per evaluation batch.
    num_workers: loader processes (0: in the main process).
    input: "images" (BEV encoders) or "panorama" (the panorama encoder); set from the model.
    load_scans: load LiDAR scans (fusion models); set from the model.
    image_size: (H, W) to resize camera images to, None for the stored size.
    panorama_size: (Hp, Wp) of the panorama (input="panorama").
    panorama_elevation_deg: (min, max) degrees, or None (from the rig).
    augment: {enabled, color_jitter: {brightness, contrast, saturation}, erase_p, random_yaw, rig: {enabled, ...}}
        (training only; ``rig``: :class:`~bevpr.data.rig_augment.RigAugment`, off unless ``rig.enabled``).
    seed: sampler / augmentation seed.
    root: dataset root override (default: from ``data``).
    """

    def __init__(
        self,
        data: dict,
        batch_size: int = 16,
        eval_batch_size: int = 32,
        num_workers: int = 2,
        input: str = "images",
        load_scans: bool = False,
        image_size: Sequence[int] | None = None,
        panorama_size: Sequence[int] | None = (128, 512),
        panorama_elevation_deg: Sequence[float] | None = None,
        augment: dict | None = None,
        seed: int = 0,
        persistent_workers: bool = True,
        pin_memory: bool = False,
        prefetch_factor: int = 2,
        separation: float | None = None,
        root: str | None = None,
    ):
        super().__init__()
        self.data = OmegaConf.to_container(data, resolve=True) if isinstance(data, DictConfig) else dict(data)
        self.batch_size = int(batch_size)
        self.eval_batch_size = int(eval_batch_size)
        self.num_workers = int(num_workers)
        if input not in ("images", "panorama"):
            raise ValueError(f"datamodule.input must be 'images' or 'panorama', got '{input}'")
        self.input = input
        self.load_scans = bool(load_scans)
        self.image_size = None if image_size is None else tuple(int(v) for v in image_size)
        self.panorama_size = None if panorama_size is None else tuple(int(v) for v in panorama_size)
        self.panorama_elevation_deg = panorama_elevation_deg
        self.augment = dict(augment or {})
        self.seed = int(seed)
        self.persistent_workers = persistent_workers
        self.pin_memory = pin_memory
        self.prefetch_factor = prefetch_factor
        self.separation = separation
        self.root_override = root
        self.positive_radius = float(self.data.get("positive_radius", 2.0))
        self.negative_radius = float(self.data.get("negative_radius", 3.0))
        self.revisit_radius = float(self.data.get("revisit_radius", 2.0))
        self.sessions = None
        self._regions_read: dict[str, set[str]] = {}  # session -> regions read (the synthetic world renders lazily)
        self.train_set = self.val_set = self.test_set = None
        self.train_positives = None
        self._sampler_state: dict | None = None  # from a checkpoint, applied to the next train sampler

    # ------------------------------------------------------------------ setup
    def _needs(self, stage: str | None) -> tuple[list[str], list[str]]:
        """(sessions, regions) a stage reads: fit = train sessions + val; validate = val; test = test."""
        names, regions = [], []
        if stage in (None, "fit"):
            names += list(self.data.get("train_sessions", []))
            regions.append("train")
        for part, stages in (("val", (None, "fit", "validate")), ("test", (None, "test"))):
            if stage in stages:
                db, queries = eval_spec(self.data, part)
                names += [db, *queries]
                regions.append(part)
        return list(dict.fromkeys(names)), regions

    def _read_sessions(self, stage: str | None = None) -> dict:
        """Read (and for the synthetic world, render when needed) the sessions a stage uses."""
        names, regions = self._needs(stage)
        if self.root_override is None and self.data.get("name") == "synthetic":
            known = known_sessions(self.data)
            for part in ("val", "test"):
                if part in regions:
                    check_sessions(self.data, part, known)
        self.sessions = dict(self.sessions or {})
        lazy = self.root_override is None and self.data.get("name") == "synthetic"  # renders only what is asked
        read = self._regions_read
        missing = [n for n in names if n not in self.sessions or (lazy and not set(regions) <= read.get(n, set()))]
        if missing:
            # a session read for fit (train, val regions) is read again with the test region when test needs it
            regions = sorted(set(regions).union(*(read.get(n, set()) for n in missing)))
            root = Path(self.root_override) if self.root_override else resolve_dataset_root(self.data, names, regions)
            if self.data.get("name") != "synthetic" or self.root_override:
                known = known_sessions(self.data, root)
                for part in ("val", "test"):
                    if part in regions:
                        check_sessions(self.data, part, known)
            self.root = root
            self.sessions.update(read_dataset(root, missing))
            for n in missing:
                read[n] = read.get(n, set()) | set(regions)
        return self.sessions

    def _eval_split(self, part: str, region: str) -> Split:
        db, queries = eval_spec(self.data, part)
        s = self._read_sessions("validate" if part == "val" else "test")
        return eval_split(part, s[db], [s[q] for q in queries], region, self.revisit_radius)

    def _dataset(self, split: Split, train: bool) -> PlaceDataset:
        aug = None
        if train and self.augment.get("enabled", True):
            cj = self.augment.get("color_jitter", {}) or {}
            aug = CameraAugment(
                brightness=float(cj.get("brightness", 0.3)),
                contrast=float(cj.get("contrast", 0.3)),
                saturation=float(cj.get("saturation", 0.3)),
                erase_p=float(self.augment.get("erase_p", 0.3)),
            )
        return PlaceDataset(
            split,
            image_hw=self.image_size,
            want_images=self.input == "images",
            panorama_hw=self.panorama_size if self.input == "panorama" else None,
            panorama_elevation_deg=self.panorama_elevation_deg,
            load_scans=self.load_scans,
            max_points=int(self.data.get("max_points", 16384)),
            camera_augment=aug,
            random_yaw=bool(train and self.augment.get("enabled", True) and self.augment.get("random_yaw", True)),
            seed=self.seed,
            rig_augment=RigAugment.from_config(self.augment.get("rig")) if train and aug is not None else None,
        )

    def dataset(self, split: Split, train: bool = False) -> PlaceDataset:
        """A :class:`PlaceDataset` over any split with this datamodule's input pipeline (the model-input
        contract: image size, panorama, LiDAR); localization builds its map and query sets through it."""
        return self._dataset(split, train)

    def setup(self, stage: str | None = None) -> None:
        s = self._read_sessions(stage)
        if stage in (None, "fit") and self.train_set is None:
            names = list(self.data.get("train_sessions", []))
            if not names:
                raise PlaceDatasetError("data.train_sessions is empty")
            split = train_split([s[n] for n in names])
            self.train_positives = positives_within(split.xy, self.positive_radius)
            n_pos = sum(len(p) > 0 for p in self.train_positives)
            if n_pos == 0:
                raise PlaceDatasetError(
                    f"train split: none of its {len(split)} frames has a positive within {self.positive_radius} m"
                )
            self.train_set = self._dataset(split, train=True)
            log.info("train split: %d frames (%d with a positive) from %s", len(split), n_pos, names)
        if stage in (None, "fit", "validate") and self.val_set is None:
            self.val_set = self._dataset(self._eval_split("val", "val"), train=False)
            log.info(
                "val split: %d database + %d query frames",
                len(self.val_set.split.db_idx),
                len(self.val_set.split.query_idx),
            )
        if stage in (None, "test") and self.test_set is None:
            self.test_set = self._dataset(self._eval_split("test", "test"), train=False)
            log.info(
                "test split: %d database + %d query frames",
                len(self.test_set.split.db_idx),
                len(self.test_set.split.query_idx),
            )

    # ------------------------------------------------------------------ loaders
    def _dist(self) -> tuple[int, int]:
        t = getattr(self, "trainer", None)
        if t is not None and t.world_size > 1:
            return t.global_rank, t.world_size
        return 0, 1

    def _loader_kwargs(self) -> dict:
        kw = {"num_workers": self.num_workers, "pin_memory": self.pin_memory}
        if self.num_workers > 0:
            kw.update(
                persistent_workers=self.persistent_workers,
                prefetch_factor=self.prefetch_factor,
                worker_init_fn=_worker_init,
            )
        return kw

    def train_batch_sampler(self) -> PositivePairBatchSampler:
        rank, world = self._dist()
        split = self.train_set.split
        sep = self.negative_radius if self.separation is None else float(self.separation)
        return PositivePairBatchSampler(
            self.train_positives,
            split.session_id,
            self.batch_size,
            xy=split.xy,
            separation=sep,
            seed=self.seed,
            rank=rank,
            world_size=world,
        )

    def train_dataloader(self) -> DataLoader:
        self.train_sampler = self.train_batch_sampler()
        if self._sampler_state is not None:  # resuming: skip the batches of this epoch the checkpoint has seen
            self.train_sampler.load_state_dict(self._sampler_state)
            self._sampler_state = None
        return DataLoader(self.train_set, batch_sampler=self.train_sampler, **self._loader_kwargs())

    def _eval_loader(self, ds: PlaceDataset) -> DataLoader:
        rank, world = self._dist()
        sampler = DistributedSampler(ds, num_replicas=world, rank=rank, shuffle=False) if world > 1 else None
        kw = self._loader_kwargs()
        kw["persistent_workers"] = False if self.num_workers > 0 else kw.get("persistent_workers", False)
        if self.num_workers == 0:
            kw.pop("persistent_workers", None)
        return DataLoader(ds, batch_size=self.eval_batch_size, shuffle=False, sampler=sampler, **kw)

    def val_dataloader(self) -> DataLoader:
        return self._eval_loader(self.val_set)

    def test_dataloader(self) -> DataLoader:
        return self._eval_loader(self.test_set)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict:
        """Saved in every checkpoint: the sampler's epoch and how many of its batches the weights have seen
        (from the trainer's progress; the sampler itself runs ahead, the loader prefetches)."""
        sampler = getattr(self, "train_sampler", None)
        if sampler is None:
            return {}
        state = sampler.state_dict()
        trainer = getattr(self, "trainer", None)
        if trainer is not None and trainer.state.fn == "fit":
            state["epoch"] = trainer.current_epoch
            state["start_batch"] = trainer.fit_loop.epoch_loop.batch_progress.current.processed
        return {"sampler": state}

    def load_state_dict(self, state: dict) -> None:
        self._sampler_state = state.get("sampler")
