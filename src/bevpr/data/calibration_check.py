"""See at once whether a place dataset's calibration and conventions are right.

``python -m bevpr.data.calibration_check <dataset_root> [--session S] [--frames N] --out DIR``

For N frames spread over each session, every frame's scan (body frame) is projected into each of
its images with the stored ``K`` and ``T_body_cam`` (:func:`bevpr.geometry.camera.project_points`,
the same code the models use), and an overlay is written: one PNG per frame with the cameras side
by side, LiDAR points coloured by depth (near = red, far = blue). Poles, building edges and the
horizon line must coincide with the points; a flipped axis or a wrong rotation shows as points on
the sky or mirrored structure. A ``summary.json`` gives per camera the fraction of points in view.
All files are written atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from bevpr.data.format import Session, atomic_write_text, read_dataset, write_image
from bevpr.geometry.camera import project_points

MAX_POINTS = 40000


def project_scan(session: Session, i: int, max_points: int | None = MAX_POINTS, seed: int = 0):
    """Project frame ``i``'s scan into each camera.

    Returns (points (P, 4) body frame, [per camera (uv (M, 2), depth (M,), index (M,) into points)]),
    keeping only points in front of the camera and inside its image.
    """
    pts = session.load_scan(i)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if max_points and len(pts) > max_points:
        pts = pts[np.sort(np.random.default_rng(seed).choice(len(pts), max_points, replace=False))]
    cal = session.calibration
    K = torch.tensor(cal.intrinsics(), dtype=torch.float64)[None]
    T = torch.tensor(cal.extrinsics(), dtype=torch.float64)[None]
    hw = torch.tensor([[c.height, c.width] for c in cal.cameras])[None]
    uv, depth, valid = project_points(torch.tensor(pts[:, :3], dtype=torch.float64), K, T, hw)
    out = []
    for v in range(len(cal.cameras)):
        idx = torch.nonzero(valid[0, v]).squeeze(1)
        out.append((uv[0, v, idx].numpy(), depth[0, v, idx].numpy(), idx.numpy()))
    return pts, out


def draw_points(image: np.ndarray, uv: np.ndarray, depth: np.ndarray, max_depth: float = 40.0, radius: int = 1):
    """RGB image with points drawn, coloured by depth (JET: red near, blue far). Returns a copy."""
    img = image.copy()
    if len(uv) == 0:
        return img
    d = np.clip(depth / max_depth, 0, 1)
    colours = cv2.applyColorMap((255 * (1 - d)).astype(np.uint8)[:, None], cv2.COLORMAP_JET)[:, 0, ::-1]
    order = np.argsort(-depth)  # far first, near on top
    pix = np.rint(uv).astype(int)
    for k in order:
        u, v = pix[k]
        if radius <= 0:
            img[v, u] = colours[k]
        else:
            cv2.circle(img, (int(u), int(v)), radius, tuple(int(c) for c in colours[k]), -1, lineType=cv2.LINE_AA)
    return img


def contact_sheet(images: Sequence[np.ndarray], names: Sequence[str], scale: float = 1.0) -> np.ndarray:
    """Images side by side (padded to a common height), each labelled with its camera name."""
    if scale != 1.0:
        images = [
            cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST if scale > 1 else cv2.INTER_AREA)
            for im in images
        ]
    H = max(im.shape[0] for im in images)
    tiles = []
    for im, name in zip(images, names):
        t = np.zeros((H + 14, im.shape[1] + 4, 3), np.uint8)
        t[14 : 14 + im.shape[0], 2 : 2 + im.shape[1]] = im
        cv2.putText(t, name, (2, 11), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)
        tiles.append(t)
    return np.concatenate(tiles, axis=1)


def check_dataset(
    root: str | Path,
    out: str | Path,
    sessions: Sequence[str] | None = None,
    frames: int = 4,
    scale: float | None = None,
    max_points: int | None = MAX_POINTS,
    radius: int | None = None,
) -> dict:
    """Write overlays for ``frames`` frames (evenly spread) of each session; returns the summary."""
    out = Path(out)
    ds = read_dataset(root, sessions)
    summary: dict = {"root": str(root), "sessions": {}}
    for name, sess in ds.items():
        cams = sess.calibration.cameras
        if scale is None:  # small images are enlarged so the points stay visible
            scale_s = max(1.0, float(np.ceil(160 / min(c.height for c in cams))))
        else:
            scale_s = float(scale)
        r = radius if radius is not None else (1 if scale_s == 1 or scale_s >= 3 else 0)
        picks = np.unique(np.linspace(0, len(sess) - 1, num=min(frames, len(sess))).round().astype(int))
        per_cam = {c.name: [] for c in cams}
        written = []
        for i in picks:
            pts, proj = project_scan(sess, int(i), max_points)
            overlays = []
            for c, img, (uv, depth, _) in zip(cams, sess.load_images(int(i)), proj):
                per_cam[c.name].append(len(uv) / max(1, len(pts)))
                big = img
                uvs = uv
                if scale_s != 1.0:
                    big = cv2.resize(img, None, fx=scale_s, fy=scale_s, interpolation=cv2.INTER_NEAREST)
                    uvs = scale_s * (uv + 0.5) - 0.5  # the pixel convention of docs/design.md under resizing
                overlays.append(draw_points(big, uvs, depth, radius=r))
            sheet = contact_sheet(overlays, [c.name for c in cams])
            p = out / name / f"{sess.frames[int(i)].frame_id:06d}.png"
            write_image(p, sheet)
            written.append(str(p))
        summary["sessions"][name] = {
            "frames": [int(sess.frames[int(i)].frame_id) for i in picks],
            "overlays": written,
            "fraction_of_points_in_view": {k: float(np.mean(v)) for k, v in per_cam.items()},
        }
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bevpr.data.calibration_check",
        description="Project each frame's LiDAR scan onto its images and write overlay PNGs.",
    )
    ap.add_argument("root", help="a prepared place dataset (directory with dataset.json)")
    ap.add_argument("--session", action="append", help="session name (repeatable); default: all")
    ap.add_argument("--frames", type=int, default=4, help="frames per session, evenly spread (default 4)")
    ap.add_argument("--out", required=True, help="output directory for the overlays")
    ap.add_argument("--scale", type=float, default=None, help="enlarge images by this factor (default: auto)")
    ap.add_argument("--max-points", type=int, default=MAX_POINTS, help="points drawn per frame (random subset)")
    args = ap.parse_args(argv)
    summary = check_dataset(args.root, args.out, args.session, args.frames, args.scale, args.max_points)
    for name, s in summary["sessions"].items():
        frac = ", ".join(f"{k} {v:.1%}" for k, v in s["fraction_of_points_in_view"].items())
        print(f"{name}: {len(s['overlays'])} overlays in {Path(args.out) / name}; points in view: {frac}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
