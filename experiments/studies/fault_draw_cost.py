"""CPU cost of the renders a study's fault draws need (test region), measured on a handful of frames:

    nice -n 19 python experiments/studies/fault_draw_cost.py robustness_deploy [--frames 6]

Lists the (session, test region) units the study's evaluations read (cached or to render, from the
session cache keys: a draw equal to a benchmark session is already there), renders ``--frames`` test
frames of the first uncached unit of a few fault families in this process and writes them as a unit
does (PNG + .npy, into a temporary folder that is then dropped: the cache is not touched), and prints CPU-s per frame (process CPU time: load-independent, unlike wall time), the load average and the
total CPU estimate for the units left to render.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bevpr.data.format import write_image, write_scan
from bevpr.data.synthetic.cache import session_key, synthetic_config
from bevpr.data.synthetic.generate import build_state, render_frame
from bevpr.study.draws import evaluation_data_config, plan_lines, render_plan
from bevpr.study.spec import expand_runs, load_study


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study")
    ap.add_argument("--frames", type=int, default=6, help="frames rendered per measured session")
    ap.add_argument("--sessions", type=int, default=3, help="uncached sessions measured (one per name prefix)")
    args = ap.parse_args()
    items = expand_runs(load_study(args.study), Path("outputs/studies"))
    units = render_plan(items)
    todo = [u for u in units if not u.cached]
    print("\n".join(plan_lines(units)[:1]))
    if not todo:
        return
    picked, seen = [], set()
    for u in todo:  # one per fault family (rot / trans / sync ...), in plan order
        fam = u.session.rstrip("0123456789cmsdeg")
        if fam not in seen:
            seen.add(fam)
            picked.append(u)
    picked = picked[: args.sessions]
    evals = [it for it in items if it.kind == "evaluate"]
    per_frame = []
    for u in picked:
        for item in evals:  # the evaluation that reads this very unit (same session key)
            data = evaluation_data_config(item)
            cfg = synthetic_config(data)
            if u.session in cfg["world"]["sessions"] and session_key(cfg, u.session) == u.key:
                break
        else:
            continue
        draw = cfg["world"]["sessions"][u.session]["faults"].get("seed")
        c0, t0 = time.process_time(), time.perf_counter()
        state = build_state(cfg, [u.session])
        build_cpu = time.process_time() - c0
        idx = state.sessions[u.session].frames_in("test")
        sel = idx[np.linspace(0, len(idx) - 1, args.frames).round().astype(int)]
        c1 = time.process_time()
        with tempfile.TemporaryDirectory() as tmp:  # rendered and written as a unit is (PNG + .npy), then dropped
            for i in sel:
                images, scan, _ = render_frame(state, u.session, int(i))
                for c, img in images.items():
                    write_image(Path(tmp) / f"images/{c}/{i:06d}.png", img)
                write_scan(Path(tmp) / f"scans/{i:06d}.npy", scan)
        cpu = (time.process_time() - c1) / len(sel)
        per_frame.append(cpu)
        print(
            f"{u.session} (draw {draw}, key {u.key}): {len(sel)} frames, {cpu:.3f} CPU-s/frame "
            f"(session setup {build_cpu:.1f} CPU-s, wall {time.perf_counter() - t0:.1f} s)"
        )
    if per_frame:
        rate = float(np.mean(per_frame))
        frames = sum(u.frames for u in todo)
        print(
            f"mean {rate:.3f} CPU-s/frame (load average {os.getloadavg()[0]:.2f}); {len(todo)} units, {frames} frames "
            f"left -> {frames * rate / 60:.1f} CPU-min (+ setup per unit), about {frames * rate / 120:.1f} min wall "
            "on 2 idle cores (2 render workers)"
        )


if __name__ == "__main__":
    main()
