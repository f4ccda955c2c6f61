"""Can a model use a rig? Before evaluating a checkpoint on another rig, check that some camera sees
the volume the model builds its BEV from."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from bevpr.data.format import PlaceDatasetError
from bevpr.geometry.camera import project_points


def bev_probe_points(bev_range: float, z_range: Sequence[float], n: int = 17) -> np.ndarray:
    """(n * n * 3, 3) body-frame points (metres) on a grid over the BEV square and its height range."""
    xy = np.linspace(-float(bev_range), float(bev_range), n)
    z = np.linspace(float(z_range[0]), float(z_range[1]), 3)
    g = np.stack(np.meshgrid(xy, xy, z, indexing="ij"), -1).reshape(-1, 3)
    return g[np.hypot(g[:, 0], g[:, 1]) > 1.0]  # not the rig itself


def usable_cameras(calibration, bev_range: float, z_range: Sequence[float]) -> list[str]:
    """Names of the rig's cameras that see part of the BEV volume (a probe point in front of the
    camera projects inside its image)."""
    cams = list(calibration.cameras)
    if not cams:
        return []
    pts = torch.from_numpy(bev_probe_points(bev_range, z_range)).float()
    out = []
    for c in cams:  # one camera at a time: cameras of a rig may have different image sizes
        K = torch.from_numpy(np.asarray(c.K, np.float32))[None, None]
        T = torch.from_numpy(np.asarray(c.T_body_cam, np.float32))[None, None]
        _, _, valid = project_points(pts[None], K, T, (int(c.height), int(c.width)))
        if bool(valid.any()):
            out.append(c.name)
    return out


def check_rig_usable(sessions, bev_range: float, z_range: Sequence[float], key: str = "data.rig") -> None:
    """Raise a :class:`PlaceDatasetError` naming ``key`` when a session's rig has no camera that sees
    the model's BEV volume (+-``bev_range`` metres, heights ``z_range``)."""
    for s in sessions:
        cams = list(s.calibration.cameras)
        if not usable_cameras(s.calibration, bev_range, z_range):
            raise PlaceDatasetError(
                f"{key}: session '{s.name}' has no camera the model can use: none of its {len(cams)} camera(s) "
                f"{[c.name for c in cams]} sees the BEV volume (+-{bev_range:g} m, z {list(z_range)} m); "
                "choose a rig with cameras that look at the surroundings"
            )
