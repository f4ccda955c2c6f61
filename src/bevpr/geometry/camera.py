"""Pinhole camera geometry: projection of body-frame points and intrinsics under crop/resize.

Pixel convention (docs/design.md): integer pixel coordinates are pixel centres, the top-left pixel's
centre is (0, 0). Cropping by (x0, y0): cx' = cx - x0. Resizing by s: c' = s (c + 0.5) - 0.5 and
f' = s f. A feature map of width W sampled at pixel u with ``grid_sample(align_corners=False)``
uses x_norm = (2u + 1) / W - 1.

Camera frame is OpenCV (x right, y down, z forward); ``T_body_cam`` maps camera points to body.
"""

from __future__ import annotations

import numpy as np
import torch

DEPTH_EPS = 1e-3  # metres: points closer than this to the image plane are invalid


def crop_intrinsics(K: np.ndarray, x0: float, y0: float) -> np.ndarray:
    """Intrinsics (3, 3) after cropping the image so that pixel (x0, y0) becomes (0, 0)."""
    K = np.array(K, dtype=np.float64)
    K[0, 2] -= x0
    K[1, 2] -= y0
    return K


def resize_intrinsics(K: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """Intrinsics (3, 3) after resizing the image by factors (sx, sy) (new size = s * old size)."""
    sy = sx if sy is None else sy
    K = np.array(K, dtype=np.float64)
    K[0, 0] *= sx
    K[0, 1] *= sx
    K[1, 1] *= sy
    K[0, 2] = sx * (K[0, 2] + 0.5) - 0.5
    K[1, 2] = sy * (K[1, 2] + 0.5) - 0.5
    return K


def rotate_intrinsics_cw(K: np.ndarray, height: int) -> np.ndarray:
    """Intrinsics after rotating an image of ``height`` rows by 90 deg clockwise (cv2.ROTATE_90_CLOCKWISE).

    A pixel (u, v) moves to (u', v') = (H - 1 - v, u). The camera frame rotates accordingly; the
    caller composes ``T_body_cam`` with :func:`rotate_cw_camera_transform`.
    """
    K = np.asarray(K, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    return np.array([[fy, 0.0, height - 1 - cy], [0.0, fx, cx], [0.0, 0.0, 1.0]])


def rotate_cw_camera_transform() -> np.ndarray:
    """T_old_new (4x4) for the camera frame of an image rotated 90 deg clockwise.

    New camera axes in old ones: x' = -y (old up becomes new right), y' = x, z' = z.
    """
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return T


def project_points(
    points_body: torch.Tensor,
    intrinsics: torch.Tensor,
    T_body_cam: torch.Tensor,
    image_hw: tuple[int, int] | torch.Tensor,
    eps: float = DEPTH_EPS,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Project body-frame points into every camera of a rig.

    Args:
        points_body: (B, N, 3) or (N, 3) points in the body frame, metres.
        intrinsics: (B, V, 3, 3) K of the images as given.
        T_body_cam: (B, V, 4, 4) camera-to-body extrinsics.
        image_hw: (H, W) of the images the intrinsics refer to (same for all views), or a
            (B, V, 2) tensor of per-view sizes.
        eps: minimum depth (metres) for a valid projection.

    Returns:
        uv: (B, V, N, 2) pixel coordinates (u right, v down; pixel centres at integers).
        depth: (B, V, N) z in the camera frame, metres.
        valid: (B, V, N) bool, depth > eps and -0.5 <= u < W - 0.5, -0.5 <= v < H - 0.5.
    """
    B, V = intrinsics.shape[:2]
    if points_body.dim() == 2:
        points_body = points_body.unsqueeze(0).expand(B, -1, -1)
    T_cam_body = torch.linalg.inv(T_body_cam)  # (B, V, 4, 4); rigid, small, exact enough
    R = T_cam_body[..., :3, :3]
    t = T_cam_body[..., :3, 3]
    pc = torch.einsum("bvij,bnj->bvni", R, points_body) + t[:, :, None, :]  # (B, V, N, 3)
    depth = pc[..., 2]
    z = depth.clamp(min=eps)
    pix = torch.einsum("bvij,bvnj->bvni", intrinsics, pc / z[..., None])
    uv = pix[..., :2]
    if isinstance(image_hw, torch.Tensor):
        H = image_hw[..., 0].to(uv.dtype)[:, :, None]
        W = image_hw[..., 1].to(uv.dtype)[:, :, None]
    else:
        H, W = float(image_hw[0]), float(image_hw[1])
    u, v = uv[..., 0], uv[..., 1]
    valid = (depth > eps) & (u >= -0.5) & (u < W - 0.5) & (v >= -0.5) & (v < H - 0.5)
    return uv, depth, valid


def pixels_to_grid(uv: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Pixel coordinates (..., 2) of an image of size (H, W) -> grid_sample coordinates in [-1, 1].

    Valid for sampling any feature map covering the same image (align_corners=False), whatever its
    resolution: x_norm = (2u + 1) / W - 1 is resolution independent.
    """
    H, W = image_hw
    x = (2.0 * uv[..., 0] + 1.0) / W - 1.0
    y = (2.0 * uv[..., 1] + 1.0) / H - 1.0
    return torch.stack([x, y], dim=-1)


def pixels_to_unit(uv: torch.Tensor, image_hw: tuple[int, int]) -> torch.Tensor:
    """Pixel coordinates (..., 2) -> normalized (x, y) in [0, 1] (mmcv deformable-attention convention)."""
    H, W = image_hw
    return torch.stack([(uv[..., 0] + 0.5) / W, (uv[..., 1] + 0.5) / H], dim=-1)
