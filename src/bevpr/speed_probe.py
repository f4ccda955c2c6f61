"""A GEMM speed probe: how fast this machine multiplies matrices right now, in fp32 and in bf16.

The benchmarks record it beside their timings, at the start and at the end of a run. The 2 cores this project
is developed on are a shared virtual machine. Its speed drifted by up to 2x within one session, and its CPU
changed between sessions: an AMX-BF16 Xeon on some days, an AVX512-BF16 EPYC without AMX on others
(docs/performance.md). The probe says which machine state a timing was taken in, and how large bf16's
arithmetic advantage is on that CPU, which bounds what mixed precision can gain. It does not make timings
from different runs comparable: ratios within one run remain the only comparisons.

    python -m bevpr.speed_probe [--size 1024] [--seconds 0.5] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

from bevpr.models.precision import cpu_bf16_path, cpu_model


def gemm_gflops(
    dtype: torch.dtype, size: int = 1024, seconds: float = 0.5, timer: Callable[[], float] = time.perf_counter
) -> float:
    """GFLOP/s of square ``size`` x ``size`` matrix products in ``dtype`` on the CPU, with torch's threads.

    One product warms up (oneDNN builds its kernel); then products run until ``seconds`` have passed, and the
    rate is 2 size^3 flops per product over the time taken. ``timer``: seconds (``time.perf_counter``).
    """
    if int(size) < 1 or not seconds > 0:
        raise ValueError(f"speed probe: size must be >= 1 and seconds > 0; got size={size}, seconds={seconds}")
    gen = torch.Generator().manual_seed(0)
    a = torch.randn(size, size, generator=gen).to(dtype)
    b = torch.randn(size, size, generator=gen).to(dtype)
    out = torch.mm(a, b)  # warm-up
    reps, start = 0, timer()
    while True:
        torch.mm(a, b, out=out)
        reps += 1
        elapsed = timer() - start
        if elapsed >= seconds:
            return 2.0 * size**3 * reps / elapsed / 1e9


def speed_probe(size: int = 1024, seconds: float = 0.5) -> dict:
    """fp32 and bf16 GEMM rates of this CPU now (``gemm_gflops``), with the CPU model and thread count.

    Returns ``{"cpu", "bf16_path", "threads", "size", "fp32_gflops", "bf16_gflops", "bf16_over_fp32", "time"}``;
    bf16 is measured also where oneDNN emulates it (then the ratio is below 1).
    """
    fp32 = gemm_gflops(torch.float32, size, seconds)
    bf16 = gemm_gflops(torch.bfloat16, size, seconds)
    return {
        "cpu": cpu_model(),
        "bf16_path": cpu_bf16_path()[1],
        "threads": torch.get_num_threads(),
        "size": int(size),
        "fp32_gflops": round(fp32, 1),
        "bf16_gflops": round(bf16, 1),
        "bf16_over_fp32": round(bf16 / fp32, 2),
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def describe(probe: dict) -> str:
    """One line for a log or a table: ``fp32 84 GFLOP/s, bf16 275 (3.3x)``."""
    return f"fp32 {probe['fp32_gflops']:.0f} GFLOP/s, bf16 {probe['bf16_gflops']:.0f} ({probe['bf16_over_fp32']:.1f}x)"


def main(argv: list[str] | None = None) -> int:
    from bevpr.data.files import atomic_write_text

    p = argparse.ArgumentParser(prog="python -m bevpr.speed_probe", description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=1024, help="matrix side (default 1024)")
    p.add_argument("--seconds", type=float, default=0.5, help="seconds per precision (default 0.5)")
    p.add_argument("--repeats", type=int, default=1, help="probes in a row (default 1)")
    p.add_argument("--out", type=Path, help="write the probes as JSON here (atomically)")
    args = p.parse_args(argv)
    if args.repeats < 1:
        p.error(f"--repeats must be >= 1; got {args.repeats}")
    probes = []
    for _ in range(args.repeats):
        probes.append(speed_probe(args.size, args.seconds))
        print(f"{probes[-1]['cpu']}, {probes[-1]['threads']} threads: {describe(probes[-1])}", flush=True)
    if args.out:
        doc = {"command": "python -m bevpr.speed_probe " + " ".join(argv if argv is not None else sys.argv[1:]),
               "probes": probes}  # fmt: skip
        atomic_write_text(args.out, json.dumps(doc, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
