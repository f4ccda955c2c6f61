"""Benchmark the synthetic-world generator: CPU time per frame, projected and measured generation time.

    python experiments/bench_synthetic.py                      # default world, 24 frames per session
    python experiments/bench_synthetic.py --profile            # + pyinstrument profile of those frames
    python experiments/bench_synthetic.py --full               # render db + query (every region) for real
    python experiments/bench_synthetic.py --sessions night fog --regions val --full   # held-out sessions

Reports CPU seconds per frame (process time, robust to other load on the machine; PNG encoding
included), the frames the request renders (buffer frames are never rendered), and the projected wall
time on N idle cores (CPU time / N). ``--full`` renders the request into a temporary cache with
``--workers`` processes and reports wall time, total CPU time (all processes), CPU / cores, the load
average and the disk used.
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

from bevpr.data.format import encode_image
from bevpr.data.synthetic.cache import requested_units, synthetic_config
from bevpr.data.synthetic.generate import build_state, render_frame
from bevpr.data.synthetic.store import ensure_synthetic

CONF = Path(__file__).resolve().parents[1] / "conf" / "data" / "synthetic.yaml"


def cpu_all() -> float:
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="default")
    ap.add_argument("--rig", default="default")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--image-size", type=int, nargs=2, default=None)
    ap.add_argument("--sessions", nargs="*", default=None, help="default: the sessions the data config uses")
    ap.add_argument("--regions", nargs="*", default=None, help="default: the regions each session is used in")
    ap.add_argument("--frames", type=int, default=24, help="frames sampled per session")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", default=None, help="--full: render into this cache root (kept) instead of a temp dir")
    args = ap.parse_args()
    d = OmegaConf.to_container(OmegaConf.load(CONF), resolve=False)
    d.update(root="/unused", rig=args.rig, seed=args.seed)
    d["world"]["size"] = args.size
    if args.image_size:
        d["image_size"] = args.image_size
    cfg = synthetic_config(d)
    units = requested_units(d, cfg, args.sessions, args.regions)
    c0 = time.process_time()
    state = build_state(cfg, list(units))
    build_cpu = time.process_time() - c0
    frames = {n: {r: len(state.sessions[n].frames_in(r)) for r in rs} for n, rs in units.items()}
    total = sum(sum(v.values()) for v in frames.values())
    out = {"size": args.size, "rig": args.rig, "seed": args.seed, "image_size": cfg["image_size"], "frames": frames}
    out.update(
        total_frames=total, build_cpu_s=round(build_cpu, 2), route_length_m=round(float(state.town.route_s[-1]), 1)
    )
    profiler = None
    if args.profile:
        from pyinstrument import Profiler

        profiler = Profiler(interval=0.002)
        profiler.start()
    cpu = []
    for n, rs in units.items():
        idx = np.concatenate([state.sessions[n].frames_in(r) for r in rs])
        for i in idx[np.linspace(0, len(idx) - 1, args.frames).astype(int)]:
            c = time.process_time()
            images, _, _ = render_frame(state, n, int(i))
            for img in images.values():
                encode_image(img, ".png")
            cpu.append(time.process_time() - c)
    if profiler is not None:
        profiler.stop()
    per = float(np.mean(cpu))
    out.update(
        cpu_s_per_frame=round(per, 4),
        projected_wall_s=round((total * per) / args.cores + build_cpu, 1),
        projected_on_cores=args.cores,
        load_avg_1min=round(os.getloadavg()[0], 2),
    )
    if args.full:
        with tempfile.TemporaryDirectory() as tmp:
            tmp = args.root or tmp
            d["root"] = tmp
            c, t = cpu_all(), time.perf_counter()
            root = ensure_synthetic(d, args.sessions, args.regions, workers=args.workers)
            wall = time.perf_counter() - t
            cpu_used = cpu_all() - c
            size = sum(p.stat().st_size for p in Path(tmp).rglob("*") if p.is_file() and not p.is_symlink())
            out["full"] = {
                "wall_s": round(wall, 1),
                "cpu_s": round(cpu_used, 1),
                "cpu_over_cores_s": round(cpu_used / args.cores, 1),
                "workers": args.workers,
                "load_avg_1min_after": round(os.getloadavg()[0], 2),
                "dataset_mb": round(size / 2**20, 1),
                "root": str(root.relative_to(tmp)),
            }
    print(json.dumps(out, indent=1))
    if profiler is not None:
        print(profiler.output_text(unicode=False, color=False))


if __name__ == "__main__":
    main()
