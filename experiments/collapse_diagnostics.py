"""Where a DFT descriptor's energy sits, at random initialization and in trained checkpoints.

The 3-epoch recipe collapsed on some seeds (docs/design.md, "Spectrum centring"). This script measures the
state behind it on one batch of places:

- ``--init-seeds S ...``: the default model (``conf/train.yaml`` plus ``--overrides``) at random
  initialization, one training batch (augmented, as training sees it). Per seed: the share of the
  descriptor's energy in the DC term, and the mean mined d(a, p) and d(a, n) (batch-hard, 2 m / 3 m) of the
  uncentred descriptors and of the same spectra centred on the batch mean.
- ``--checkpoints PATH ...``: trained checkpoints, one validation batch, in evaluation mode. Per
  checkpoint: the DC share and the angular-frequency-0 share (the rings' mean profile: the column of the
  crop at sector frequency 0) of the descriptor's energy, the median pairwise L2 distance of the
  descriptors, and the reduced (1-channel) map's mean, its spread over cells, and its spread across places.

    python experiments/collapse_diagnostics.py --init-seeds 0 3 4 --checkpoints RUN/checkpoints/last.ckpt \
        --out experiments/results/collapse_diagnostics.json

Shares are means over the batch's places; distances are between L2-normalized descriptors (0 to 2).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch
import torch.nn.functional as F

from bevpr.data.files import atomic_write_text

CONF = Path(__file__).resolve().parents[1] / "conf"


def _spectrum_and_map(model, batch: dict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(cropped magnitude (B, D), reduced map (B, 1, R, S), descriptor (B, D)) of one forward pass."""
    head = model.aggregator
    seen = {}
    hook = head.reduce.register_forward_hook(lambda mod, inp, out: seen.__setitem__("map", out.detach().float()))
    try:
        with torch.no_grad():
            out = model(batch)
    finally:
        hook.remove()
    red = seen["map"]
    return head.dft.spectrum(red), red, out["descriptor"].float()


def _crop_indices(R: int, S: int, crop: int) -> tuple[int, int]:
    """(index of DC in the flattened crop, column of sector frequency 0 in the crop)."""
    r0, s0 = R // 2 - crop // 2, S // 2 - crop // 2
    return (R // 2 - r0) * crop + (S // 2 - s0), S // 2 - s0


def _mined(desc: torch.Tensor, positions: torch.Tensor) -> dict:
    from bevpr.training.mining import batch_hard, pair_masks
    from bevpr.training.module import pairwise_l2

    pos, neg = pair_masks(positions, 2.0, 3.0)
    m = batch_hard(pairwise_l2(desc), pos, neg)
    v = m.valid
    return {"pos_dist": float(m.pos_dist[v].mean()), "neg_dist": float(m.neg_dist[v].mean()), "anchors": int(v.sum())}


def init_state(seed: int, overrides: list[str]) -> dict:
    import lightning as L
    from hydra import compose, initialize_config_dir

    from bevpr.data import keys
    from bevpr.data.inputs import build_datamodule
    from bevpr.training.module import PlaceRecognitionModule

    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"seed={seed}", "paths.output_dir=.", "datamodule.num_workers=0", *overrides])
    L.seed_everything(seed, workers=True)
    module = PlaceRecognitionModule(cfg).eval()  # eval: an unseen centring subtracts zero (the uncentred head)
    dm = build_datamodule(cfg.datamodule, module.model.input_spec)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    spec, red, _ = _spectrum_and_map(module.model, batch)
    dc, _ = _crop_indices(*red.shape[-2:], module.model.aggregator.dft.crop)
    energy = spec.square() / spec.square().sum(1, keepdim=True)
    xy = batch[keys.POSITION]
    return {
        "seed": seed,
        "places": len(spec),
        "dc_share": float(energy[:, dc].mean()),
        "uncentred": _mined(F.normalize(spec, dim=1), xy),
        "centred_on_batch_mean": _mined(F.normalize(spec - spec.mean(0), dim=1), xy),
    }


def checkpoint_state(path: Path) -> dict:
    from bevpr.data.inputs import build_datamodule
    from bevpr.training.module import PlaceRecognitionModule, pairwise_l2

    module = PlaceRecognitionModule.load_from_checkpoint(str(path), map_location="cpu", weights_only=False).eval()
    dm = build_datamodule(module.cfg.datamodule, module.model.input_spec)
    dm.setup("fit")
    batch = next(iter(dm.val_dataloader()))
    spec, red, desc = _spectrum_and_map(module.model, batch)
    crop = module.model.aggregator.dft.crop
    dc, col0 = _crop_indices(*red.shape[-2:], crop)
    energy = spec.square() / spec.square().sum(1, keepdim=True)
    d = pairwise_l2(desc)
    off = d[~torch.eye(len(d), dtype=torch.bool)]
    return {
        "checkpoint": str(path),
        "epoch": int(torch.load(path, map_location="cpu", weights_only=False).get("epoch", -1)),
        "centre": bool(getattr(module.model.aggregator, "centring", None) is not None),
        "places": len(spec),
        "dc_share": float(energy[:, dc].mean()),
        "angular_frequency_0_share": float(energy.view(-1, crop, crop)[:, :, col0].sum(1).mean()),
        "median_pairwise_distance": float(off.median()),
        "reduced_map": {
            "mean": float(red.mean()),
            "std_over_cells": float(red.flatten(1).std(1).mean()),
            "std_across_places": float(red.std(0).mean()),
        },
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--init-seeds", type=int, nargs="*", default=[])
    ap.add_argument("--overrides", nargs="*", default=[], help="train overrides for the --init-seeds models")
    ap.add_argument("--checkpoints", type=Path, nargs="*", default=[])
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    for p in args.checkpoints:
        if not p.is_file():
            print(f"{p}: no such checkpoint", file=sys.stderr)
            return 2
    res = {
        "command": "python experiments/collapse_diagnostics.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "init": [init_state(s, list(args.overrides)) for s in args.init_seeds],
        "checkpoints": [checkpoint_state(p) for p in args.checkpoints],
    }
    atomic_write_text(args.out, json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
