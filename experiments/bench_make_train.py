"""`make train` wall time, this tree against a baseline commit, in alternating child processes.

Each pair runs the default training (``python -m bevpr.train``, world cached under ``BEVPR_DATA_ROOT``) once
from a git worktree of ``--baseline`` and once from this tree, in alternating order (pair k starts with the
baseline when k is even), so a slow spell of a shared machine hits both sides alike. Per child: wall seconds,
user and system CPU seconds and peak resident memory (``resource.getrusage`` of the finished child), the
phases read from its ``train.log`` (start-up until the first log line, fit, test), and its test R@1.
Before and after each child, a GEMM speed probe (``bevpr.speed_probe``: fp32 and bf16 GFLOP/s of the CPU then)
records the machine's state, which on a shared machine drifts within a session.
Results are written after every child (a stopped run keeps what finished; ``--resume`` skips those).

Usage: python experiments/bench_make_train.py --baseline 8e7efa7 [--pairs 1] [--out FILE] [--resume]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

from bevpr.data.files import atomic_write_text
from bevpr.models.precision import cpu_model
from bevpr.reporting.results import git_commit
from bevpr.speed_probe import speed_probe

ROOT = Path(__file__).resolve().parents[1]
STAMP = re.compile(r"^\[(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3})\]")


def _git(*args: str, cwd: Path = ROOT) -> str:
    return subprocess.run(["git", *args], cwd=cwd, check=True, capture_output=True, text=True).stdout.strip()


def worktree(commit: str, where: Path) -> Path:
    """A detached worktree of ``commit`` at ``where`` (reused when it is already there at that commit)."""
    full = _git("rev-parse", commit)
    if where.is_dir() and _git("rev-parse", "HEAD", cwd=where) == full:
        return where
    _git("worktree", "add", "--force", "--detach", str(where), full)
    return where


def log_phases(log: Path) -> dict:
    """Seconds from the first to the last log line, and where the test split starts (from train.log)."""
    times, test_start = [], None
    for line in log.read_text().splitlines():
        m = STAMP.match(line)
        if not m:
            continue
        t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
        times.append(t)
        if test_start is None and "test split" in line:
            test_start = t
    if not times:
        return {}
    out = {"first_log": times[0], "last_log": times[-1]}
    if test_start is not None:
        out["fit_s"], out["test_s"] = test_start - times[0], times[-1] - test_start
    return out


def run_child(tree: Path, run_dir: Path, extra: list[str]) -> dict:
    env = dict(os.environ, PYTHONPATH=str(tree / "src"))
    run_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with open(run_dir / "console.log", "w") as console:
        proc = subprocess.Popen(
            [sys.executable, "-m", "bevpr.train", f"hydra.run.dir={run_dir}", *extra],
            cwd=tree, env=env, stdout=console, stderr=subprocess.STDOUT,
        )  # fmt: skip
        _, status, usage = os.wait4(proc.pid, 0)  # this child's own rusage (peak RSS included)
    wall = time.time() - t0
    code = os.waitstatus_to_exitcode(status)
    if code:
        tail = (run_dir / "console.log").read_text()[-3000:]
        raise SystemExit(f"{tree}: bevpr.train failed (exit {code}), {run_dir / 'console.log'}:\n{tail}")
    row = {"wall_s": wall, "user_s": usage.ru_utime, "system_s": usage.ru_stime,
           "peak_rss_mb": usage.ru_maxrss / 1024, "run_dir": str(run_dir)}  # fmt: skip
    phases = log_phases(run_dir / "train.log")
    if phases:
        row["startup_s"] = phases["first_log"] - t0
        row.update({k: v for k, v in phases.items() if k.endswith("_s")})
    summary = run_dir / "test_summary.json"
    if summary.is_file():
        r1 = json.loads(summary.read_text())["sessions"]
        row["test_R@1"] = {name: f"{s['R@1']['k']}/{s['R@1']['n']}" for name, s in r1.items()}
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--baseline", required=True, help="commit to compare against (checked out as a git worktree)")
    p.add_argument("--pairs", type=int, default=1)
    p.add_argument("--worktree", type=Path, default=ROOT / "outputs" / "bench_make_train" / "baseline")
    p.add_argument("--runs", type=Path, default=ROOT / "outputs" / "bench_make_train" / "runs")
    p.add_argument("--out", type=Path, default=ROOT / "outputs" / "bench_make_train.json")
    p.add_argument("--resume", action="store_true", help="keep the children already in --out")
    p.add_argument("--no-probe", dest="probe", action="store_false", help="skip the GEMM speed probes (1 s each)")
    p.add_argument("extra", nargs="*", help="train overrides for both sides")
    args = p.parse_args(argv)
    base = worktree(args.baseline, args.worktree.resolve())
    commits = {"baseline": _git("rev-parse", "--short", "HEAD", cwd=base), "this": git_commit(ROOT)}
    doc = json.loads(args.out.read_text()) if args.resume and args.out.is_file() else None
    if doc is None:
        doc = {"command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]), "commits": commits,
               "machine": {"cpu": cpu_model(), "platform": platform.platform(), "cores": os.cpu_count(),
                           "load_average_start": list(os.getloadavg())}, "children": []}  # fmt: skip
    else:
        # A ratio means something only within one CPU and one pair of trees: never resume across either.
        if doc["machine"].get("cpu") != cpu_model():
            p.error(f"--resume: {args.out} was measured on {doc['machine'].get('cpu')!r}, this machine is "
                    f"{cpu_model()!r}; write to another --out")  # fmt: skip
        if doc.get("commits") != commits:
            p.error(f"--resume: {args.out} compares {doc.get('commits')}, this run {commits}; write to another --out")
    done = {(c["pair"], c["side"]) for c in doc["children"]}
    for k in range(args.pairs):
        for side in ("baseline", "this") if k % 2 == 0 else ("this", "baseline"):
            if (k, side) in done:
                continue
            tree = base if side == "baseline" else ROOT
            print(f"pair {k}: {side} ({commits[side]}) ...", flush=True)
            probe = speed_probe() if args.probe else None
            row = run_child(tree, (args.runs / f"pair{k}_{side}").resolve(), args.extra)
            if probe:
                row["speed_probe"] = {"before": probe, "after": speed_probe()}
            doc["children"].append({"pair": k, "side": side, **row})
            print(f"  wall {row['wall_s']:.1f} s", flush=True)
            doc["machine"]["load_average_end"] = list(os.getloadavg())
            args.out.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.out, json.dumps(doc, indent=2))
    walls = {s: [c["wall_s"] for c in doc["children"] if c["side"] == s] for s in ("baseline", "this")}
    if walls["baseline"] and walls["this"]:
        doc["median_wall_s"] = {s: statistics.median(w) for s, w in walls.items()}
        doc["this_over_baseline_wall"] = doc["median_wall_s"]["this"] / doc["median_wall_s"]["baseline"]
        atomic_write_text(args.out, json.dumps(doc, indent=2))
        print(f"median wall: baseline {doc['median_wall_s']['baseline']:.1f} s, this {doc['median_wall_s']['this']:.1f} s "
              f"(ratio {doc['this_over_baseline_wall']:.2f})")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
