"""How rotation invariant is a trained model? Descriptor gap of a place seen at another heading vs the gap
to a place 10 m away, and the yaw head's error on the rotated rig.

For each frame of a session (region selectable) the rig is yawed exactly by d (docs/design.md random-yaw
augmentation: T_body_cam <- R_z(d) T_body_cam, images untouched; the rig's yaw relative to the original is
-d) and re-embedded. Printed per d: median L2 descriptor gap (descriptors are L2-normalized, so gaps lie in
[0, 2]), the same for frames 8-12 m apart, their ratio, and the median |estimate_yaw - (-d)| in degrees.
Also, from the data itself: the gap between database and query frames within 2 m driven in the same vs the
opposite direction.

    python experiments/rotation_gap.py <run folder or .ckpt> [--region test] [--out rotation_gap.json]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
import torch

from bevpr.data import keys
from bevpr.data.augment import yaw_matrix
from bevpr.data.datamodule import resolve_dataset_root
from bevpr.data.files import atomic_write_text
from bevpr.localize import Localizer
from bevpr.models.yaw import estimate_yaw


def embed_session(loc: Localizer, ds, yaw_d: float | None, batch_size: int = 16):
    """Descriptors (N, D) and polar BEVs (N, C, R, S) of a dataset, the rig optionally yawed by ``yaw_d``."""
    desc, polar = [], []
    Rz = torch.from_numpy(yaw_matrix(yaw_d)).float() if yaw_d else None
    for start in range(0, len(ds), batch_size):
        samples = [ds[i] for i in range(start, min(len(ds), start + batch_size))]
        batch = {k: torch.stack([s[k] for s in samples]) for k in samples[0] if torch.is_tensor(samples[0][k])}
        if Rz is not None:
            batch[keys.T_BODY_CAM] = Rz @ batch[keys.T_BODY_CAM]
            if keys.POINTS in batch:
                batch[keys.POINTS][..., :3] = batch[keys.POINTS][..., :3] @ Rz[:3, :3].T
        out = loc.embed(batch)
        desc.append(out["descriptor"])
        if "polar_bev" in out:
            polar.append(out["polar_bev"].float())
    return torch.cat(desc), (torch.cat(polar) if polar else None)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoint")
    ap.add_argument("--region", default="test")
    ap.add_argument("--angles", default="90,180,37,11", help="degrees")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.manual_seed(0)
    loc = Localizer.from_checkpoint(args.checkpoint)
    data_cfg = loc.cfg["data"]
    root = resolve_dataset_root(data_cfg)
    db_name = data_cfg["test"]["database"]
    q_name = data_cfg["test"]["queries"][0]
    ds = loc.dataset(root, db_name, args.region)
    xy = ds.split.xy
    base, base_polar = embed_session(loc, ds, None)
    dist = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    far = [np.flatnonzero((dist[i] >= 8) & (dist[i] <= 12)) for i in range(len(xy))]
    rng = np.random.default_rng(0)
    pairs = np.array([(i, rng.choice(f)) for i, f in enumerate(far) if len(f)])
    gap_10m = (base[pairs[:, 0]] - base[pairs[:, 1]]).norm(dim=1).numpy()
    res = {
        "checkpoint": str(args.checkpoint),
        "session": db_name,
        "region": args.region,
        "frames": len(ds),
        "median_gap_10m": float(np.median(gap_10m)),
        "rotations": {},
    }
    print(
        f"{len(ds)} frames of {db_name}:{args.region}; median descriptor gap to a frame 8-12 m away: "
        f"{np.median(gap_10m):.4f}"
    )
    for deg in [float(a) for a in args.angles.split(",")]:
        d = math.radians(deg)
        rot, rot_polar = embed_session(loc, ds, d)
        gap = (rot - base).norm(dim=1).numpy()
        row = {"median_gap": float(np.median(gap)), "ratio_to_10m": float(np.median(gap) / np.median(gap_10m))}
        if base_polar is not None:
            est = estimate_yaw(rot_polar, base_polar).numpy()
            err = np.degrees(np.abs(np.angle(np.exp(1j * (est - (-d))))))
            row["median_yaw_err_deg"] = float(np.median(err))
        res["rotations"][f"{deg:g}"] = row
        print(
            f"rig yawed {deg:6.1f} deg: median gap {row['median_gap']:.4f} (x{row['ratio_to_10m']:.3f} of the 10 m gap)"
            + (f", yaw-head error median {row['median_yaw_err_deg']:.2f} deg" if "median_yaw_err_deg" in row else "")
        )
    # real revisits: query frames within 2 m of a database frame, same vs opposite direction
    qds = loc.dataset(root, q_name, args.region)
    qdesc, _ = embed_session(loc, qds, None)
    qd = np.linalg.norm(qds.split.xy[:, None] - xy[None], axis=-1)
    j = qd.argmin(axis=1)
    ok = qd[np.arange(len(j)), j] <= 2.0
    dyaw = np.abs(np.angle(np.exp(1j * (qds.split.yaw - ds.split.yaw[j]))))
    g = (qdesc - base[j]).norm(dim=1).numpy()
    for name, m in (("same_direction", ok & (dyaw < math.pi / 2)), ("opposite_direction", ok & (dyaw >= math.pi / 2))):
        if m.any():
            res[f"revisit_gap_{name}"] = float(np.median(g[m]))
            print(
                f"query-db revisits within 2 m, {name.replace('_', ' ')}: {m.sum()} pairs, median gap {np.median(g[m]):.4f}"
            )
    if args.out:
        atomic_write_text(args.out, json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
