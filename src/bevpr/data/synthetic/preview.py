"""Contact sheet of one frame: every camera view and a LiDAR bird's-eye view (PNG)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from bevpr.data.format import atomic_write_bytes, encode_image, read_dataset


def lidar_bev(points: np.ndarray, bev_range: float, size: int) -> np.ndarray:
    """RGB uint8 (size, size, 3) top view of body-frame points (N, 4): up = +x (forward), left = +y;
    colour by height, brightness by intensity."""
    img = np.zeros((size, size, 3), dtype=np.uint8)
    x, y, z, it = points[:, 0], points[:, 1], points[:, 2], points[:, 3]
    r = ((bev_range - x) / (2 * bev_range) * size).astype(int)
    c = ((bev_range - y) / (2 * bev_range) * size).astype(int)
    ok = (r >= 0) & (r < size) & (c >= 0) & (c < size)
    hz = np.clip(z / 8.0, 0, 1)
    col = cv2.applyColorMap((hz[ok] * 255).astype(np.uint8)[:, None], cv2.COLORMAP_TURBO)[:, 0, ::-1]
    col = (col * (0.5 + 0.5 * np.clip(it[ok], 0, 1))[:, None]).astype(np.uint8)
    img[r[ok], c[ok]] = col
    m = size // 2
    cv2.arrowedLine(img, (m, m), (m, m - size // 12), (255, 255, 255), 1, tipLength=0.3)
    return img


def write_contact_sheet(
    root: str | Path, bev_range: float = 32.0, session: str | None = None, frame: int | None = None, scale: int = 2
) -> Path:
    """Write ``<root>/preview.png``: the camera views of one frame (default: the middle frame of the
    ``query`` session, else the first session) in rig order, and a LiDAR BEV of +-``bev_range`` m."""
    root = Path(root)
    sessions = read_dataset(root)
    name = session or ("query" if "query" in sessions else next(iter(sessions)))
    s = sessions[name]
    i = len(s) // 2 if frame is None else frame
    views = s.load_images(i)
    H = views[0].shape[0] * scale
    tiles = []
    for img, cam in zip(views, s.calibration.cameras):
        t = cv2.resize(img, (img.shape[1] * scale, H), interpolation=cv2.INTER_NEAREST)
        cv2.putText(t, cam.name, (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1)
        tiles.append(t)
    bev = lidar_bev(s.load_scan(i), bev_range, H)
    cv2.putText(bev, "lidar", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 0), 1)
    if len(tiles) > 2:  # two rows of views for a compact sheet
        half = (len(tiles) + 1) // 2
        rows = [np.concatenate(tiles[:half], 1), np.concatenate(tiles[half:], 1)]
        width = max(r.shape[1] for r in rows)
        rows = [np.pad(r, ((0, 0), (0, width - r.shape[1]), (0, 0))) for r in rows]
        views_img = np.concatenate(rows, 0)
        bev = cv2.resize(bev, (2 * H, 2 * H), interpolation=cv2.INTER_NEAREST)
    else:
        views_img = np.concatenate(tiles, 1)
    sheet = np.concatenate([views_img, np.zeros((views_img.shape[0], 4, 3), np.uint8), bev], 1)
    path = root / "preview.png"
    atomic_write_bytes(path, encode_image(sheet, ".png"))
    return path
