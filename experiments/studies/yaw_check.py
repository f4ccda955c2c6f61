"""Where a model's yaw error comes from: phase correlation of each test query with its nearest database frame
(the true place: retrieval plays no part), split by same-direction and opposite-direction revisits, on the raw
polar BEVs and on the BEVs minus their image-independent part (the BEV of all-zero images of the same rig).

    nice -n 19 python experiments/studies/yaw_check.py <run>/checkpoints/best.ckpt [--queries 40] [data.key=value ...]

Prints per group the median |yaw error|, the share of estimates within 5 deg of 0 (the BEVs align unrotated)
and the share of the BEV energy that does not depend on the images. An estimate stuck at 0 for revisits driven
the other way (true relative yaw ~180 deg) gives errors of ~180 deg: a body-fixed pattern that dominates the
BEV (an under-trained encoder), not a sign convention (a sign error maps 180 to -180 = 180 and stays right there).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from omegaconf import OmegaConf

from bevpr.data import keys
from bevpr.evaluate import build_datamodule, load_module, merge_into_checkpoint_config
from bevpr.evaluation.yaw_error import estimate_pair_yaws, yaw_errors_deg


def _polar(model, batch: dict) -> torch.Tensor:
    with torch.no_grad():
        return model(batch)["polar_bev"].float()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt")
    ap.add_argument("--queries", type=int, default=40, help="test queries (half forward, half reversed if any)")
    ap.add_argument("overrides", nargs="*", help="data.* overrides merged into the checkpoint's data config")
    args = ap.parse_args()
    module, train_cfg = load_module(args.ckpt)
    user = OmegaConf.from_dotlist([o.lstrip("+") for o in args.overrides])
    merged = merge_into_checkpoint_config(
        OmegaConf.create(train_cfg), user, [o.lstrip("+").split("=")[0] for o in args.overrides]
    )
    dm = build_datamodule(module, merged)
    dm.setup("test")
    ds = dm.test_set
    split = ds.split
    xy, yaw = np.asarray(split.xy), np.asarray(split.yaw)
    db, q = np.asarray(split.db_idx), np.asarray(split.query_idx)
    d = np.linalg.norm(xy[q][:, None] - xy[db][None], axis=-1)
    nn = db[d.argmin(1)]
    gt = np.degrees(np.angle(np.exp(1j * (yaw[q] - yaw[nn]))))
    rev = np.abs(gt) > 90
    pick = np.concatenate([np.flatnonzero(~rev)[: args.queries // 2], np.flatnonzero(rev)[: args.queries // 2]])
    frames = sorted(set(q[pick].tolist()) | set(nn[pick].tolist()))
    pos = {f: i for i, f in enumerate(frames)}
    model = module.model.eval()
    collate = dm.test_dataloader().collate_fn
    polars, fixed = [], []
    for s in range(0, len(frames), 16):
        batch = collate([ds[f] for f in frames[s : s + 16]])
        polars.append(_polar(model, batch))
        zero = {**batch, keys.IMAGES: torch.zeros_like(batch[keys.IMAGES])}
        fixed.append(_polar(model, zero))
    P, Z = torch.cat(polars), torch.cat(fixed)
    qi = torch.tensor([pos[f] for f in q[pick]])
    ri = torch.tensor([pos[f] for f in nn[pick]])
    share = float((Z**2).sum() / (P**2).sum())
    cen = (P - P.mean(0, keepdim=True)).flatten(1)
    cz = (Z - Z.mean(0, keepdim=True)).flatten(1)
    print(
        f"{args.ckpt}: {len(pick)} query / nearest-database pairs ({int(rev[pick].sum())} driven the other way); "
        f"energy of the image-independent BEV / BEV = {share:.2f}; "
        f"cos(BEV, BEV of zero images) = {float(torch.nn.functional.cosine_similarity(P.flatten(1), Z.flatten(1)).mean()):.3f}"
        f" (centred over frames: {float(torch.nn.functional.cosine_similarity(cen, cz).mean()):.3f})"
    )
    for name, A in (("raw BEV", P), ("BEV - BEV(zero images)", P - Z)):
        est = estimate_pair_yaws(A[qi], A[ri])
        err = yaw_errors_deg(est, np.radians(gt[pick]), np.zeros(len(pick)))
        at0 = np.abs(np.degrees(est)) < 5
        for g, m in (("same direction", ~rev[pick]), ("other direction", rev[pick])):
            if m.any():
                print(
                    f"  {name:24s} {g:15s}: median |yaw error| {np.median(err[m]):6.1f} deg, "
                    f"estimate within 5 deg of 0: {int(at0[m].sum())}/{int(m.sum())}"
                )


if __name__ == "__main__":
    main()
