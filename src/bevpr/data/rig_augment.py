"""Training-time rig augmentation: make a BEV model see other camera rigs than the one it is trained on.

Per training sample and camera (all draws from the sample's ``numpy.random.Generator``, so reproducible
whatever the number of workers):

- **mounting rotation** (``mount_rot_sigma_deg``): the camera is turned about its optical centre by a small
  rotation (roll, pitch, yaw ~ N(0, sigma), camera frame: x right, y down, z forward). A rotation about the
  optical centre is exactly a homography of the image, ``H = K R^T K^-1``, so the image is warped and
  ``T_body_cam`` is updated to ``T_body_cam @ R``: image and calibration stay consistent (a rig mounted at
  other angles, the vehicle pitching), unlike a calibration error.
- **focal length** (``zoom``): a crop of ``1 / s`` of the image (random position) resized back to the image size,
  ``s ~ U(zoom)``, ``s >= 1``, with the intrinsics changed accordingly (a longer lens). It is applied in the same
  warp as the rotation (one bilinear resampling).
- **camera dropout** (``camera_dropout_p``): each camera is left out (``image_valid`` False) with this probability;
  at least one camera is kept (a rig with fewer cameras).
- **calibration noise** (``calib_rot_sigma_deg``, ``calib_trans_sigma_m``): the recorded ``T_body_cam`` is
  perturbed (camera-frame rotation, body-frame translation) while the image is left as it is: the model is
  trained with the calibration error of a real rig, as the synthetic world's ``faults`` render it.

Pixels the warp brings in from outside the original image are set to the ImageNet mean, i.e. 0 after
normalization, like random erasing. Off by default (``datamodule.augment.rig.enabled``); when off no random
number is drawn, so the default training is unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields

import cv2
import numpy as np

from bevpr.errors import ConfigError
from bevpr.geometry.transforms import euler_to_matrix

CONFIG_KEY = "datamodule.augment.rig"


@dataclass(frozen=True)
class RigAugment:
    """Per-camera rig augmentation (module docstring). Angles in degrees, translations in metres."""

    camera_dropout_p: float = 0.0
    zoom: tuple[float, float] = (1.0, 1.0)
    mount_rot_sigma_deg: float = 0.0
    calib_rot_sigma_deg: float = 0.0
    calib_trans_sigma_m: float = 0.0

    def __post_init__(self):
        z = tuple(float(v) for v in self.zoom)
        if len(z) != 2 or not (1.0 <= z[0] <= z[1]) or not math.isfinite(z[1]):
            raise ConfigError(f"{CONFIG_KEY}.zoom: expected [min, max] with 1 <= min <= max, got {list(self.zoom)}")
        object.__setattr__(self, "zoom", z)
        if not 0.0 <= float(self.camera_dropout_p) < 1.0:
            raise ConfigError(
                f"{CONFIG_KEY}.camera_dropout_p: expected a probability in [0, 1), got {self.camera_dropout_p}"
            )
        for name in ("mount_rot_sigma_deg", "calib_rot_sigma_deg", "calib_trans_sigma_m"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"{CONFIG_KEY}.{name}: expected a finite value >= 0, got {getattr(self, name)}")

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> RigAugment | None:
        """The augmentation of ``datamodule.augment.rig`` ({enabled, ...}), or None when absent or disabled.
        An unknown key is an error naming it and the known ones."""
        if not cfg or not cfg.get("enabled", False):
            return None
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - known - {"enabled"})
        if unknown:
            raise ConfigError(f"{CONFIG_KEY}: unknown key(s) {unknown}; known: enabled, {', '.join(sorted(known))}")
        kw = {k: cfg[k] for k in known if k in cfg}
        if "zoom" in kw:
            kw["zoom"] = tuple(kw["zoom"])
        return cls(**kw)

    @property
    def warps(self) -> bool:
        return self.mount_rot_sigma_deg > 0 or self.zoom[1] > 1.0

    def apply(
        self, imgs: list[np.ndarray], Ks: np.ndarray, Ts: np.ndarray, rng: np.random.Generator
    ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
        """Augment one rig sample.

        Args:
            imgs: V images (H, W, 3) float32 in [0, 1] (not modified).
            Ks: (V, 3, 3) intrinsics of those images (pixel centres at integers).
            Ts: (V, 4, 4) camera-to-body extrinsics.
            rng: the sample's generator.
        Returns:
            (images, K (V, 3, 3) float32, T_body_cam (V, 4, 4) float32, kept (V,) bool): the images as seen by
            the augmented rig with its true intrinsics and the recorded (possibly noisy) extrinsics.
        """
        V = len(imgs)
        Ks_out = np.array(Ks, dtype=np.float64, copy=True)
        Ts_out = np.array(Ts, dtype=np.float64, copy=True)
        out = list(imgs)
        if self.warps:
            for v in range(V):
                out[v], Ks_out[v], Ts_out[v] = self._warp(imgs[v], Ks_out[v], Ts_out[v], rng)
        if self.calib_rot_sigma_deg > 0 or self.calib_trans_sigma_m > 0:
            ang = np.deg2rad(self.calib_rot_sigma_deg) * rng.standard_normal((V, 3))
            trans = self.calib_trans_sigma_m * rng.standard_normal((V, 3))
            for v in range(V):
                Ts_out[v, :3, :3] = Ts_out[v, :3, :3] @ _rotation(ang[v])
                Ts_out[v, :3, 3] += trans[v]
        kept = np.ones(V, bool)
        if self.camera_dropout_p > 0 and V > 1:
            kept = rng.random(V) >= self.camera_dropout_p
            if not kept.any():
                kept[int(rng.integers(V))] = True
        return out, Ks_out.astype(np.float32), Ts_out.astype(np.float32), kept

    def _warp(
        self, img: np.ndarray, K: np.ndarray, T: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One camera: rotation about the optical centre + zoom, as one homography (module docstring)."""
        H, W = img.shape[:2]
        R = _rotation(np.deg2rad(self.mount_rot_sigma_deg) * rng.standard_normal(3))
        s = float(rng.uniform(*self.zoom)) if self.zoom[1] > self.zoom[0] else self.zoom[0]
        # new pixel = s * old + t: the new image [-0.5, W - 0.5) must lie inside the old one (s >= 1)
        tx = float(rng.uniform(-(s - 1.0) * (W - 0.5), (s - 1.0) * 0.5))
        ty = float(rng.uniform(-(s - 1.0) * (H - 0.5), (s - 1.0) * 0.5))
        A = np.array([[s, 0.0, tx], [0.0, s, ty], [0.0, 0.0, 1.0]])
        K_new = A @ K
        Hm = K_new @ R.T @ np.linalg.inv(K)  # old pixel -> new pixel
        warped = cv2.warpPerspective(
            img,
            Hm,
            (W, H),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=_IMAGENET_MEAN_RGB,
        )
        T_new = np.array(T, dtype=np.float64, copy=True)
        T_new[:3, :3] = T_new[:3, :3] @ R
        return warped.astype(np.float32, copy=False), K_new, T_new


# the pixel value that is 0 after ImageNet normalization (bevpr.data.place_dataset.IMAGENET_MEAN)
_IMAGENET_MEAN_RGB = (0.485, 0.456, 0.406)


def _rotation(a: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) radians in the camera frame -> R, as the synthetic faults draw it."""
    return euler_to_matrix(a[0], a[1], a[2])
