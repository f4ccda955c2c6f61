"""Benchmark the synthetic-world generator: frames per second and projected generation time.

    python experiments/bench_synthetic.py                      # default world, 24 frames per session
    python experiments/bench_synthetic.py --size tiny --full   # time a complete generation (2 workers)

Reports CPU seconds per frame (process time, robust to other load on the machine) split into
cameras and LiDAR, the frame count of the world, and the projected wall time on N free cores
(CPU time / N). ``--full`` additionally generates the whole dataset into a temporary directory
with ``--workers`` processes and reports the measured wall time and frames/s.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
from omegaconf import OmegaConf

from bevpr.data.synthetic.generate import build_state, generate, render_frame, synthetic_config

CONF = Path(__file__).resolve().parents[1] / "conf" / "data" / "synthetic.yaml"


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="default")
    ap.add_argument("--rig", default="default")
    ap.add_argument("--image-size", type=int, nargs=2, default=None)
    ap.add_argument("--frames", type=int, default=24, help="frames sampled per session")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    d = OmegaConf.to_container(OmegaConf.load(CONF), resolve=False)
    d["root"] = "/unused"
    d["rig"] = args.rig
    d["world"]["size"] = args.size
    if args.image_size:
        d["image_size"] = args.image_size
    cfg = synthetic_config(d)
    c0 = time.process_time()
    state = build_state(cfg)
    build_cpu = time.process_time() - c0
    out = {
        "size": args.size,
        "rig": args.rig,
        "image_size": cfg["image_size"],
        "build_cpu_s": round(build_cpu, 2),
        "route_length_m": round(float(state.town.route_s[-1]), 1),
        "frames": {n: len(c.traj.s) for n, c in state.sessions.items()},
    }
    total = sum(out["frames"].values())
    cpu = []
    for n, ctx in state.sessions.items():
        for i in np.linspace(0, len(ctx.traj.s) - 1, args.frames).astype(int):
            c = time.process_time()
            render_frame(state, n, int(i))
            cpu.append(time.process_time() - c)
    per = float(np.mean(cpu))
    out.update(
        {
            "cpu_s_per_frame": round(per, 4),
            "frames_per_cpu_s": round(1 / per, 2),
            "projected_wall_s": round((total * per) / args.cores + build_cpu, 1),
            "projected_on_cores": args.cores,
            "load_avg_1min": os.getloadavg()[0],
        }
    )
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            c_self, c_kids, t = time.process_time(), children_cpu(), time.perf_counter()
            stats = generate(cfg, Path(tmp) / "ds", workers=args.workers)
            wall = time.perf_counter() - t
            cpu_all = (time.process_time() - c_self) + (children_cpu() - c_kids)
            size = sum(p.stat().st_size for p in (Path(tmp) / "ds").rglob("*") if p.is_file())
        out["full"] = {
            **stats,
            "wall_s": round(wall, 1),
            "cpu_s": round(cpu_all, 1),
            "cpu_over_cores_s": round(cpu_all / args.cores, 1),
            "dataset_mb": round(size / 2**20, 1),
        }
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
