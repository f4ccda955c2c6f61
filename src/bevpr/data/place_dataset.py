"""Splits of a place dataset and the torch ``Dataset`` that turns frames into samples (batch keys).

A :class:`Split` is a list of frames (session, frame index) with positions and yaws; evaluation
splits also say which frames are queries (the rest is the database). :class:`PlaceDataset` reads a
frame's images (resized to the configured size, intrinsics adjusted), and, when asked, builds the
equirectangular panorama and loads the LiDAR scan. Calibration is read once per session (it lives
in the :class:`~bevpr.data.format.Session`), never per step.

``__getitem__`` accepts an index or ``(index, sample_seed)`` (the batch sampler passes per-sample
seeds so that augmentation is reproducible whatever the number of workers).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.utils.data import Dataset

from bevpr.data import keys
from bevpr.data.augment import CameraAugment, rotate_body_frame
from bevpr.data.format import PlaceDatasetError, Session, read_image
from bevpr.data.panorama import get_projector, roll_for_yaw, yaw_to_columns
from bevpr.data.rig_augment import RigAugment
from bevpr.errors import ConfigError
from bevpr.geometry.camera import resize_intrinsics

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)


@dataclass
class Split:
    """Frames of one split. Arrays (N,) aligned; ``sessions`` are the distinct sessions used."""

    name: str
    sessions: list[Session]
    session_id: np.ndarray
    frame: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray
    is_query: np.ndarray = field(default=None)  # (N,) bool; None for training splits

    def __len__(self) -> int:
        return len(self.frame)

    @property
    def query_idx(self) -> np.ndarray:
        return np.flatnonzero(self.is_query)

    @property
    def db_idx(self) -> np.ndarray:
        return np.flatnonzero(~self.is_query)

    def frame_name(self, i: int) -> str:
        s = self.sessions[self.session_id[i]]
        return f"{s.name}/{s.frames[self.frame[i]].frame_id}"

    def frame_id(self, i: int) -> int:
        return int(self.sessions[self.session_id[i]].frames[self.frame[i]].frame_id)

    def session_name(self, i: int) -> str:
        return self.sessions[self.session_id[i]].name


def _region_frames(session: Session, region: str | None) -> np.ndarray:
    """Frame rows of ``region``; every frame for region None or "all" (localization maps, query sessions)."""
    if region in (None, "", "all"):
        return np.arange(len(session))
    return np.flatnonzero(session.regions == region)


def make_split(name: str, parts: Sequence[tuple[Session, str, bool]]) -> Split:
    """Split from (session, region, is_query) parts, in order."""
    sessions: list[Session] = []
    sid, frm, qry = [], [], []
    for session, region, is_query in parts:
        if session not in sessions:
            sessions.append(session)
        f = _region_frames(session, region)
        sid.append(np.full(len(f), sessions.index(session)))
        frm.append(f)
        qry.append(np.full(len(f), is_query))
    sid = np.concatenate(sid) if sid else np.zeros(0, int)
    frm = np.concatenate(frm) if frm else np.zeros(0, int)
    xy = np.array([sessions[s].xy[f] for s, f in zip(sid, frm)]).reshape(-1, 2)
    yaw = np.array([sessions[s].yaw[f] for s, f in zip(sid, frm)], dtype=np.float64)
    return Split(
        name,
        sessions,
        sid.astype(np.int64),
        frm.astype(np.int64),
        xy,
        yaw,
        np.concatenate(qry).astype(bool) if qry else np.zeros(0, bool),
    )


def train_split(sessions: Sequence[Session], region: str = "train") -> Split:
    """Train-region frames of the training sessions; raises a clear error when empty."""
    split = make_split("train", [(s, region, False) for s in sessions])
    if len(split) == 0:
        raise PlaceDatasetError(
            f"train split is empty: no frame with region '{region}' in sessions {[s.name for s in sessions]}"
        )
    return split


def eval_split(name: str, database: Session, queries: Sequence[Session], region: str, revisit_radius: float) -> Split:
    """Database session's and query sessions' frames of ``region``; database frames first.

    Raises a clear error when the database or a query session has no frame in the region, or when a
    query session has no frame with a database place within ``revisit_radius`` at all.
    """
    split = make_split(name, [(database, region, False)] + [(q, region, True) for q in queries])
    n_db = int((~split.is_query).sum())
    if n_db == 0:
        raise PlaceDatasetError(f"{name} split: database session '{database.name}' has no frame in region '{region}'")
    tree = cKDTree(split.xy[~split.is_query])
    for q in queries:
        sel = split.is_query & (split.session_id == split.sessions.index(q))
        if not sel.any():
            raise PlaceDatasetError(f"{name} split: query session '{q.name}' has no frame in region '{region}'")
        d, _ = tree.query(split.xy[sel], k=1)
        if not np.any(d <= revisit_radius):
            raise PlaceDatasetError(
                f"{name} split: query session '{q.name}' has no positives at all: none of its {int(sel.sum())} "
                f"'{region}' frames has a database ('{database.name}') frame within {revisit_radius} m "
                f"(nearest is {d.min():.1f} m away)"
            )
    return split


def positives_within(xy: np.ndarray, radius: float) -> list[np.ndarray]:
    """Per frame, the indices of the other frames within ``radius`` metres (KD-tree, computed once)."""
    tree = cKDTree(xy)
    lists = tree.query_ball_point(xy, r=radius)
    return [np.array(sorted(j for j in lst if j != i), dtype=np.int64) for i, lst in enumerate(lists)]


class PlaceDataset(Dataset):
    """Samples of a :class:`Split` as dicts of tensors with the batch keys (docs/design.md, "Batches and model outputs").

    Args:
        split: the frames.
        image_hw: (H, W) the images are resized to (intrinsics adjusted); None keeps the stored size.
        want_images: put ``images``/``intrinsics``/``T_body_cam``/``image_valid`` in the sample.
        panorama_hw: (Hp, Wp) to build ``panorama`` (None: no panorama).
        panorama_elevation_deg: (min, max) degrees, or None (automatic from the rig).
        load_scans: put ``points`` (max_points, 4) and ``points_valid`` in the sample.
        camera_augment: per-camera photometric augmentation (training only) or None.
        random_yaw: rotate the body frame by a uniform random yaw in [-pi, pi) (training only).
        rig_augment: per-camera rig augmentation (:mod:`bevpr.data.rig_augment`, training only) or None;
            camera images only (not with a panorama).
        seed: base seed of the per-sample generators when no sample seed is given.
    """

    def __init__(
        self,
        split: Split,
        image_hw: Sequence[int] | None = None,
        want_images: bool = True,
        panorama_hw: Sequence[int] | None = None,
        panorama_elevation_deg: Sequence[float] | None = None,
        load_scans: bool = False,
        max_points: int = 16384,
        camera_augment: CameraAugment | None = None,
        random_yaw: bool = False,
        seed: int = 0,
        rig_augment: RigAugment | None = None,
    ):
        self.split = split
        self.want_images = want_images
        self.panorama_hw = None if panorama_hw is None else (int(panorama_hw[0]), int(panorama_hw[1]))
        self.panorama_elev = (
            None if panorama_elevation_deg is None else tuple(math.radians(float(e)) for e in panorama_elevation_deg)
        )
        self.load_scans = load_scans
        self.max_points = int(max_points)
        self.camera_augment = camera_augment
        self.random_yaw = random_yaw
        self.seed = int(seed)
        if rig_augment is not None and panorama_hw is not None:
            raise ConfigError(
                "datamodule.augment.rig: the rig augmentation works on camera images (BEV encoders), not on the "
                "panorama (encoder=panorama); set datamodule.augment.rig.enabled=false"
            )
        self.rig_augment = rig_augment
        self.num_views = max(len(s.calibration.cameras) for s in split.sessions)
        # calibration, once per session: K for the output size, T_body_cam, output size
        self._calib = []
        for s in split.sessions:
            cams = s.calibration.cameras
            if image_hw is None:
                sizes = {(c.height, c.width) for c in cams}
                if len(sizes) != 1:
                    raise PlaceDatasetError(
                        f"session '{s.name}': cameras have different image sizes {sorted(sizes)}; set "
                        "datamodule.image_size to resize them to one size"
                    )
                hw = sizes.pop()
            else:
                hw = (int(image_hw[0]), int(image_hw[1]))
            Ks = np.stack([resize_intrinsics(c.K, hw[1] / c.width, hw[0] / c.height) for c in cams]).astype(np.float32)
            Ts = s.calibration.extrinsics()
            self._calib.append((hw, Ks, Ts, s.calibration.T_body_lidar.astype(np.float32)))
        hws = {c[0] for c in self._calib}
        if len(hws) != 1:
            raise PlaceDatasetError(
                f"{split.name} split: sessions have different image sizes {sorted(hws)}; set datamodule.image_size"
            )
        self.image_hw = hws.pop()

    def __len__(self) -> int:
        return len(self.split)

    def _load_images(self, sess: Session, f: int, hw: tuple[int, int]) -> list[np.ndarray]:
        out = []
        for c in sess.calibration.cameras:
            img = read_image(sess.image_path(f, c.name), (c.width, c.height), c.name)
            if (img.shape[0], img.shape[1]) != hw:
                img = cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_AREA)
            out.append(img)
        return out

    def __getitem__(self, item) -> dict[str, torch.Tensor]:
        if isinstance(item, (tuple, list)):
            i, sample_seed = int(item[0]), int(item[1])
            rng = np.random.default_rng(sample_seed)
        else:
            i = int(item)
            rng = np.random.default_rng([self.seed, i])
        sp = self.split
        sid, f = int(sp.session_id[i]), int(sp.frame[i])
        sess = sp.sessions[sid]
        hw, Ks, Ts, T_lidar = self._calib[sid]
        yaw = float(sp.yaw[i])
        d = float(rng.uniform(-math.pi, math.pi)) if self.random_yaw else 0.0
        if self.panorama_hw is not None and d != 0.0:  # whole columns so that the roll is exact
            d = yaw_to_columns(d, self.panorama_hw[1]) * 2 * math.pi / self.panorama_hw[1]

        raw = self._load_images(sess, f, hw)
        imgs = [im.astype(np.float32) * np.float32(1.0 / 255.0) for im in raw]
        if self.camera_augment is not None:
            imgs = [self.camera_augment.jitter(im, rng) for im in imgs]
        V = len(imgs)
        kept = None
        if self.rig_augment is not None:  # after the calibration lookup: per-sample K, T_body_cam, views kept
            imgs, Ks, Ts, kept = self.rig_augment.apply(imgs, Ks, Ts, rng)
        sample: dict[str, torch.Tensor] = {}
        if self.panorama_hw is not None:
            proj = get_projector(Ks, Ts, hw, self.panorama_hw, self.panorama_elev)
            pano = proj(imgs)  # (Hp, Wp, 3) in [0, 1], unseen 0
            if d != 0.0:
                pano = roll_for_yaw(pano, yaw_to_columns(d, self.panorama_hw[1]))
            pano = ((pano - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)
            if self.camera_augment is not None:
                pano = self.camera_augment.erase(np.ascontiguousarray(pano), rng)
            sample[keys.PANORAMA] = torch.from_numpy(np.ascontiguousarray(pano, dtype=np.float32))
        T_out, yaw_out, _, T_lidar_out = rotate_body_frame(d, Ts, yaw, None, T_lidar) if d else (Ts, yaw, None, T_lidar)
        if self.want_images:
            arr = np.zeros((self.num_views, 3, hw[0], hw[1]), np.float32)
            for v, im in enumerate(imgs):
                if kept is not None and not kept[v]:
                    continue  # a dropped camera: zeros, image_valid False
                x = ((im - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)
                if self.camera_augment is not None:
                    x = self.camera_augment.erase(np.ascontiguousarray(x), rng)
                arr[v] = x
            K_pad = np.tile(np.eye(3, dtype=np.float32), (self.num_views, 1, 1))
            T_pad = np.tile(np.eye(4, dtype=np.float32), (self.num_views, 1, 1))
            K_pad[:V], T_pad[:V] = Ks, T_out
            valid = np.zeros(self.num_views, bool)
            valid[:V] = True if kept is None else kept
            sample[keys.IMAGES] = torch.from_numpy(arr)
            sample[keys.INTRINSICS] = torch.from_numpy(K_pad)
            sample[keys.T_BODY_CAM] = torch.from_numpy(T_pad)
            sample[keys.IMAGE_VALID] = torch.from_numpy(valid)
        if self.load_scans:
            pts = sess.load_scan(f)
            pts = pts[np.isfinite(pts).all(axis=1)]  # NaN/inf rows must not use up the point budget
            n = len(pts)
            if n > self.max_points:
                pts = pts[np.sort(rng.choice(n, self.max_points, replace=False))]
            if d:
                _, _, pts, _ = rotate_body_frame(d, Ts[:1], yaw, pts)
            out = np.zeros((self.max_points, 4), np.float32)
            out[: len(pts)] = pts
            valid = np.zeros(self.max_points, bool)
            valid[: len(pts)] = True
            sample[keys.POINTS] = torch.from_numpy(out)
            sample[keys.POINTS_VALID] = torch.from_numpy(valid)
            sample[keys.T_BODY_LIDAR] = torch.from_numpy(np.asarray(T_lidar_out, np.float32))
        sample[keys.POSITION] = torch.tensor(sp.xy[i], dtype=torch.float32)
        sample[keys.YAW] = torch.tensor(yaw_out, dtype=torch.float32)
        sample[keys.INDEX] = torch.tensor(i, dtype=torch.long)
        sample[keys.SESSION] = torch.tensor(sid, dtype=torch.long)
        return sample

    def preview_image(self, i: int) -> np.ndarray:
        """RGB uint8 (H, W, 3) for visualization: the panorama, or the cameras side by side."""
        sp = self.split
        sid, f = int(sp.session_id[i]), int(sp.frame[i])
        hw, Ks, Ts, _ = self._calib[sid]
        raw = self._load_images(sp.sessions[sid], f, hw)
        if self.panorama_hw is not None:
            return get_projector(Ks, Ts, hw, self.panorama_hw, self.panorama_elev)(raw)
        return np.concatenate(raw, axis=1)
