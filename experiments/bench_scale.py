"""Scale benchmark of the map index (retrieval only): 10^6 places = a real map + distractors.

    # 1. descriptors (torch; the trained model): real map and query frames, another town, distractors
    python experiments/bench_scale.py prepare --checkpoint RUN_OR_CKPT --out /tmp/bench_scale [--places 1000000]
    # 2. per index: build, then in a fresh process load and query (numpy + FAISS only, no torch)
    python experiments/bench_scale.py run --data /tmp/bench_scale [--results experiments/results/bench_scale]

One job per module: :mod:`bench_scale_data` makes the places and queries (what they are: its docstring),
:mod:`bench_scale_workers` builds one index or times one index's queries in a fresh process,
:mod:`bench_scale_report` writes the results files; this module is the command line and the run.

Exact search over all N places (``flat``) is the reference: "agreement" is how often an index's top-1 is
the exact top-1, and R@1 counts a top-1 that is a real map frame within ``radius`` metres.
Each index is built in its own process (``nice -n 5``; right before its queries, or all side by side
first with ``--parallel-builds``) and queried in a fresh one (so resident memory is the index's), one index at a time, with FAISS on ``--threads`` threads
and ``OMP_WAIT_POLICY=PASSIVE`` (the machine is shared). Reported per setting: single-query
latency (median / p90 wall, mean CPU), batched latency (batches of 200), RSS (VmRSS, split into
anonymous and file-backed pages), peak RSS, build time, agreement and R@1 with 95% Wilson intervals,
and the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
from bench_scale_data import prepare
from bench_scale_workers import worker_build, worker_query

# bench_scale_report (scipy via bevpr.evaluation) is imported in run() only: the worker processes import
# this module, and their resident memory must be the index's, not scipy's

PACKING = {"rings": 40, "sectors": 120, "crop": 16, "channels": 1}
INDEXES = {
    "flat": {"spec": {"kind": "flat"}, "sweep": [{}], "single": 40},
    "ivf_pq": {
        "spec": {"kind": "ivf_pq", "nlist": 2048, "pq_m": 36, "pq_nbits": 8, "train_size": 80_000},
        "sweep": [{"nprobe": p, "rerank": r} for r in (32, 64, 128) for p in (8, 16, 24, 32, 64)],
    },
    "hnsw": {
        # M = 8, ef_construction = 32: the graph build is the costliest step here (~ M x ef_construction)
        "spec": {"kind": "hnsw", "hnsw_storage": "pq", "pq_m": 36, "hnsw_m": 8, "ef_construction": 32},
        "sweep": [{"ef_search": e, "rerank": r} for r in (64, 128) for e in (32, 128, 512)],
    },
    "hnsw_sq8": {
        # graph distances on 8-bit scalar-quantized vectors (1 byte a dimension) instead of 36-byte PQ codes
        "spec": {"kind": "hnsw", "hnsw_storage": "sq8", "hnsw_m": 8, "ef_construction": 32},
        "sweep": [{"ef_search": e, "rerank": 64} for e in (16, 32, 64, 128)],
    },
}


def _start(cmd: str, args, **kw) -> tuple:
    """Start a worker process -> (process, its report file, load average at the start)."""
    report = Path(args.work) / f"{cmd}_{kw['name']}.json"
    argv = [sys.executable, __file__, cmd, "--data", args.data, "--index", kw["index"], "--report", str(report)]
    argv += ["--threads", str(args.threads), "--single", str(kw.get("single", args.single))]
    for key in ("config", "sweep", "out_prefix"):
        if key in kw:
            argv += [f"--{key.replace('_', '-')}", kw[key]]
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    if cmd == "_build":  # long jobs yield to the other users of the machine; the short timed queries do not
        argv = ["nice", "-n", "5", *argv]
    return subprocess.Popen(argv, env=env), report, os.getloadavg()


def _finish(job: tuple) -> dict:
    proc, report, load = job
    if proc.wait() != 0:
        raise SystemExit(f"worker {report.stem} failed (exit {proc.returncode})")
    return {**json.loads(report.read_text()), "loadavg_before": load, "loadavg_after": os.getloadavg()}


def _worker(cmd: str, args, **kw) -> dict:
    return _finish(_start(cmd, args, **kw))


def run(args) -> None:
    from bench_scale_report import count, write_results

    data = Path(args.data)
    info = json.loads((data / "info.json").read_text())
    meta = np.load(data / "meta.npz")
    args.work = str(data / "work")
    Path(args.work).mkdir(exist_ok=True)
    n_real = info["real_map_frames"]
    q_xy, db_xy = meta["query_xy"], meta["db_xy"]
    # as the evaluation does: queries without any map frame within the radius are left out of R@1
    has_pos = np.linalg.norm(q_xy[:, None] - db_xy[None], axis=-1).min(axis=1) <= args.radius
    test = meta["query_regions"] == "test"

    def correct(top1: np.ndarray) -> np.ndarray:
        real = top1 < n_real
        d = np.linalg.norm(db_xy[np.where(real, top1, 0)] - q_xy, axis=1)
        return real & (d <= args.radius)

    places = np.load(data / "places.npy", mmap_mode="r")
    q = meta["queries"].astype(np.float64)
    db = np.asarray(places[:n_real], np.float64)
    map_only = np.argmin((db**2).sum(1)[None] - 2 * q @ db.T, axis=1)
    results = {
        "command": " ".join(sys.argv),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "faiss_threads": args.threads},
        "data": info,
        "radius_m": args.radius,
        "r1_exact_real_map_only": {
            "all": count(correct(map_only)[has_pos]),
            "test": count(correct(map_only)[has_pos & test]),
        },
        "queries_without_map_frame_within_radius": int((~has_pos).sum()),
        "indexes": {},
    }
    exact = None
    names = args.indexes.split(",")

    # by default each index is built right before its queries, so that no build competes with the timed
    # queries; --parallel-builds runs the builds side by side (faster; recorded per index)
    def start_build(n):
        cfg = json.dumps({**INDEXES[n], "packing": PACKING})
        return _start("_build", args, name=n, index=str(Path(args.work) / f"index_{n}"), config=cfg)

    builds = {n: start_build(n) for n in names} if args.parallel_builds else {}
    for name in names:
        cfg = INDEXES[name]
        index_dir = str(Path(args.work) / f"index_{name}")
        build = _finish(builds[name] if name in builds else start_build(name))
        build["builds_running_during_queries"] = [n for n, b in builds.items() if b[0].poll() is None]
        prefix = str(Path(args.work) / name)
        query = _worker(
            "_query",
            args,
            name=name,
            index=index_dir,
            sweep=json.dumps(cfg["sweep"]),
            out_prefix=prefix,
            single=cfg.get("single", args.single),
        )
        for row in query["settings"]:
            ids = np.load(f"{prefix}_{row['tag']}_ids.npy")
            dist = np.load(f"{prefix}_{row['tag']}_dist.npy")
            if name == "flat":
                exact, exact_dist = ids, dist
            ok = correct(ids[:, 0])
            row["r1"] = {"all": count(ok[has_pos]), "test": count(ok[has_pos & test])}
            if exact is not None:
                ok, ok_exact = ok & has_pos, correct(exact[:, 0]) & has_pos
                same = ids[:, 0] == exact[:, 0]
                row["top1_equals_exact"] = count(same)
                # re-ranked distances are exact: where the top-1 agrees, so does its distance
                row["top1_distance_max_abs_diff_vs_exact"] = float(np.abs(dist[same, 0] - exact_dist[same, 0]).max())
                row["r1_discordant_vs_exact"] = {
                    "exact_only": int((ok_exact & ~ok).sum()),
                    "index_only": int((ok & ~ok_exact).sum()),
                }
        results["indexes"][name] = {"spec": cfg["spec"], "build": build, "query": query}
        for f in Path(index_dir).glob("*"):
            f.unlink()
        write_results(results, Path(args.results))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prepare")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--places", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("run")
    p.add_argument("--data", required=True)
    p.add_argument("--results", default="experiments/results/bench_scale")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--single", type=int, default=300, help="queries timed one by one per setting")
    p.add_argument("--indexes", default="flat,ivf_pq,hnsw,hnsw_sq8", help="comma-separated subset of INDEXES")
    p.add_argument("--radius", type=float, default=2.0, help="metres: a top-1 within it is correct")
    p.add_argument("--parallel-builds", action="store_true", help="build all indexes side by side first")
    for name in ("_build", "_query"):
        p = sub.add_parser(name)
        for a in ("--data", "--index", "--report", "--config", "--sweep", "--out-prefix"):
            p.add_argument(a)
        p.add_argument("--threads", type=int, default=2)
        p.add_argument("--single", type=int, default=300)
    args = ap.parse_args()
    {"prepare": prepare, "run": run, "_build": worker_build, "_query": worker_query}[args.cmd](args)


if __name__ == "__main__":
    main()
