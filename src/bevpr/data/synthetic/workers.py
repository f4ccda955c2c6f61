"""Write whole (session, region) units of the synthetic world with worker processes.

Frames are rendered in chunks by a process pool (forked workers inherit the world state; spawned
ones rebuild it); each unit is finalized, and handed to ``on_done``, as soon as its last frame is
in, so a long batch that is interrupted keeps the units it finished. This module only schedules and
writes: what a frame contains is :func:`bevpr.data.synthetic.generate.render_frame`.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import resource
import time
from collections.abc import Callable
from pathlib import Path

from bevpr.data.format import SessionWriter, write_image, write_scan
from bevpr.data.synthetic.generate import SessionContext, WorldState, build_state, render_frame

_STATE: WorldState | None = None
_OUT: dict[str, str] = {}


def _init_worker(cfg: dict, names: list[str], out: dict[str, str]) -> None:
    global _STATE, _OUT
    if _STATE is None or _STATE.cfg != cfg or set(names) - set(_STATE.sessions):
        _STATE = build_state(cfg, names)
    _OUT = out


def _work(task: tuple[str, str, list[int]]) -> list[dict]:
    session, region, frames = task
    assert _STATE is not None
    sdir = Path(_OUT[f"{session}/{region}"])
    recs = []
    for i in frames:
        images, scan, rec = render_frame(_STATE, session, i)
        for c, img in images.items():
            write_image(sdir / f"images/{c}/{i:06d}.png", img)
        write_scan(sdir / f"scans/{i:06d}.npy", scan)
        recs.append(rec)
    return recs


def _progress(total: int, desc: str):
    import sys

    from tqdm.auto import tqdm

    interactive = sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit="frame", dynamic_ncols=True, mininterval=0.5 if interactive else 15.0)


def cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children, seconds."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def render_units(
    cfg: dict,
    units: dict[tuple[str, str], Path],
    workers: int = 1,
    chunk: int = 8,
    on_done: Callable[[str, str, SessionContext], None] | None = None,
) -> dict:
    """Render each (session, region) of ``units`` into its directory (fresh; a complete session
    directory of that region's frames afterwards), calling ``on_done(session, region, context)``
    when a unit is finalized. Returns timing statistics."""
    global _STATE, _OUT
    t0, c0 = time.perf_counter(), cpu_seconds()
    names = list(dict.fromkeys(n for n, _ in units))
    state = build_state(cfg, names)
    t_build = time.perf_counter() - t0
    writers = {(n, r): SessionWriter(d.parent, d.name, state.rig) for (n, r), d in units.items()}
    tasks, left = [], {}
    for n, r in units:
        idx = state.sessions[n].frames_in(r).tolist()
        tasks += [(n, r, idx[a : a + chunk]) for a in range(0, len(idx), chunk)]
        left[(n, r)] = len(range(0, len(idx), chunk))
    total = sum(len(t[2]) for t in tasks)
    out = {f"{n}/{r}": str(d) for (n, r), d in units.items()}
    bar = _progress(total, "synthetic")
    t1 = time.perf_counter()
    _STATE, _OUT = state, out  # inherited by forked workers; spawned ones rebuild it
    pool = None
    if workers > 1 and len(tasks) > 1:
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        pool = mp.get_context(method).Pool(workers, initializer=_init_worker, initargs=(cfg, names, out))
        results = pool.imap(_work, tasks)
    else:
        results = map(_work, tasks)
    try:
        for (n, r, _frames), recs in zip(tasks, results):
            for rec in recs:
                writers[(n, r)].add_frame(
                    rec["frame_id"], rec["timestamp_us"], rec["position"], rec["quaternion"], rec["region"],
                    images=None, has_scan=True, extras=rec["extras"],
                )  # fmt: skip
            bar.update(len(recs))
            left[(n, r)] -= 1
            if left[(n, r)] == 0:
                writers[(n, r)].finalize()
                if on_done is not None:
                    on_done(n, r, state.sessions[n])
    finally:
        bar.close()
        if pool is not None:
            pool.close()
            pool.join()
        _STATE, _OUT = None, {}
    t_render = time.perf_counter() - t1
    return {
        "frames": total,
        "build_s": round(t_build, 2),
        "render_s": round(t_render, 2),
        "cpu_s": round(cpu_seconds() - c0, 1),
        "frames_per_s": round(total / max(t_render, 1e-9), 2),
        "workers": workers,
        "load_avg_1min": round(os.getloadavg()[0], 2),
    }
