"""The polar resampling and the yaw head's phase correlation, forward + backward, against their former
implementations, interleaved in one process.

The two fp32 islands that every precision runs between the Cartesian BEV and the losses:

- ``resample``: :func:`bevpr.geometry.polar.cartesian_to_polar` (dense @ CSR on the CPU) against
  ``grid_sample`` on the same grid (the former code, still the path on other devices);
- ``yaw``: :meth:`bevpr.models.yaw.YawHead.pair_logits` (rfft with a half-size backward) against the
  same phase correlation on autograd's ``torch.fft.rfft``;
- ``both``: the two in sequence, resampling then the yaw loss, as a training step runs them.

Shapes are the training step's: a batch of 16 places, a 32 x 32 Cartesian BEV, 40 rings x 120 sectors,
128 channels (the visual BEV) and 256 (visual + LiDAR after fusion). Every repeat times each case once,
old and new alternating, so drifting load hits both alike; the medians and new / old ratios are printed
and written to ``--out``.

    python experiments/bench_polar_yaw.py [--repeats 15] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
import torch.nn.functional as F

from bevpr.allocator import configure_cpu_allocator
from bevpr.data.files import atomic_write_text
from bevpr.geometry.polar import cartesian_to_polar, polar_sampling_grid
from bevpr.models.precision import cpu_model
from bevpr.models.yaw import YawHead, yaw_bins
from bevpr.reporting.results import git_commit
from bevpr.speed_probe import speed_probe

PLACES, CELLS, RINGS, SECTORS = 16, 32, 40, 120


def grid_sample_polar(bev: torch.Tensor) -> torch.Tensor:
    """The former :func:`cartesian_to_polar`: grid_sample at the polar cell centres."""
    grid = polar_sampling_grid(RINGS, SECTORS).to(bev.dtype).expand(bev.shape[0], -1, -1, -1)
    return F.grid_sample(bev, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def autograd_rfft_logits(head: YawHead, polar: torch.Tensor, query: torch.Tensor, reference: torch.Tensor):
    """The former phase correlation of pairs: the same arithmetic on autograd's rfft."""
    spec = torch.fft.rfft(polar, dim=-1)
    cross = (torch.conj(spec[query]) * spec[reference]).sum(dim=(1, 2))
    cross = cross / (cross.abs() + 1e-8)
    return head.temperature * torch.fft.irfft(cross, n=polar.shape[-1], dim=-1)


def cases(channels: int) -> dict[str, tuple[Callable, Callable]]:
    """(old, new) closures of one forward + backward each, on fixed random inputs."""
    g = torch.Generator().manual_seed(0)
    bev = torch.randn(PLACES, channels, CELLS, CELLS, generator=g, requires_grad=True)
    polar = torch.randn(PLACES, channels, RINGS, SECTORS, generator=g, requires_grad=True)
    head = YawHead()
    query = torch.arange(PLACES)
    reference = torch.roll(query, 1)  # every place paired with another, as the batch's positives are
    target = yaw_bins(torch.rand(PLACES, generator=g) * 6.28, SECTORS)

    def yaw_loss(p: torch.Tensor, logits_of) -> torch.Tensor:
        return F.cross_entropy(logits_of(head, p, query, reference), target)

    def new_logits(h, p, q, r):
        return h.pair_logits(p, q, r)

    def resample_old():
        return grid_sample_polar(bev).sum()

    def resample_new():
        return cartesian_to_polar(bev, RINGS, SECTORS).sum()

    def yaw_old():
        return yaw_loss(polar, autograd_rfft_logits)

    def yaw_new():
        return yaw_loss(polar, new_logits)

    def both_old():
        return yaw_loss(grid_sample_polar(bev), autograd_rfft_logits)

    def both_new():
        return yaw_loss(cartesian_to_polar(bev, RINGS, SECTORS), new_logits)

    def fwd_bwd(fn, wrt):
        def step():
            torch.autograd.grad(fn(), wrt)

        return step

    return {
        "resample": (fwd_bwd(resample_old, bev), fwd_bwd(resample_new, bev)),
        "yaw": (fwd_bwd(yaw_old, polar), fwd_bwd(yaw_new, polar)),
        "both": (fwd_bwd(both_old, bev), fwd_bwd(both_new, bev)),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=15)
    p.add_argument("--warmup", type=int, default=2)
    p.add_argument("--channels", type=int, nargs="+", default=[128, 256])
    p.add_argument("--out", type=Path)
    args = p.parse_args(argv)
    allocator = configure_cpu_allocator("reuse")  # as bevpr.train on the CPU
    torch.set_num_threads(os.cpu_count() or 1)
    probe_start = speed_probe()
    results: dict[str, dict] = {}
    for channels in args.channels:
        for name, (old, new) in cases(channels).items():
            times: dict[str, list[float]] = {"old": [], "new": []}
            for rep in range(args.warmup + args.repeats):
                order = (("old", old), ("new", new)) if rep % 2 == 0 else (("new", new), ("old", old))
                for side, fn in order:
                    t0 = time.perf_counter()
                    fn()
                    if rep >= args.warmup:
                        times[side].append(time.perf_counter() - t0)
            med = {side: statistics.median(ts) for side, ts in times.items()}
            key = f"{name}/{channels}ch"
            results[key] = {"old_ms": 1e3 * med["old"], "new_ms": 1e3 * med["new"], "new_over_old": med["new"] / med["old"],
                            "old_runs_ms": [1e3 * t for t in times["old"]], "new_runs_ms": [1e3 * t for t in times["new"]]}  # fmt: skip
            print(f"{key:<16} old {1e3 * med['old']:7.1f} ms   new {1e3 * med['new']:7.1f} ms   "
                  f"new/old {med['new'] / med['old']:.2f}", flush=True)  # fmt: skip
    doc = {
        "commit": git_commit(),
        "command": "python experiments/bench_polar_yaw.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": {
            "cpu_model": cpu_model(),
            "platform": platform.platform(),
            "torch": torch.__version__,
            "threads": torch.get_num_threads(),
            "cpu_allocator": allocator,
            "speed_probe": {"start": probe_start, "end": speed_probe()},
        },  # fmt: skip
        "shapes": {"places": PLACES, "cartesian": CELLS, "rings": RINGS, "sectors": SECTORS},
        "method": "forward + backward of each case; old and new alternate within every repeat; medians",
        "results": results,
    }
    if args.out:
        atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
