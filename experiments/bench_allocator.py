"""``cpu_allocator=reuse`` vs ``system``: the same work in alternating child processes, A B A B ...

Two measurements, each a list of child processes run one after the other with the two allocators
alternating (so drifting load hits both alike); per child the process's user and system CPU seconds, minor
page faults and peak resident memory (``getrusage`` of the child):

- ``step``: ``experiments/bench_train_step.py`` (the default model's training step, stage by stage) with
  ``--override cpu_allocator=...``; its median step times are read from its results file. With
  ``--fp32-baseline`` each pair also runs the step in ``32-true`` with glibc's defaults (the step before bf16
  and the allocator), and ``reuse_over_system_32_true`` is the default step against it.
- ``train`` (``--train``): the whole default training, ``python -m bevpr.train`` (what ``make train`` runs),
  with the world already cached; wall time from start to exit.

Ratios reuse / system (medians over the children of each side) are printed and written with every child's
figures to ``--out``. Run it on otherwise idle cores (the load average is recorded).

    python experiments/bench_allocator.py [--pairs 2] [--train] [--fp32-baseline] [--out FILE.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bevpr.data.files import atomic_write_text
from bevpr.models.precision import cpu_bf16_path, cpu_model

ROOT = Path(__file__).resolve().parents[1]
MODES = ("system", "reuse")


def run_child(cmd: list[str]) -> dict:
    """Run one child to completion; its wall, CPU, faults and peak RSS (its own rusage, from ``wait4``)."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL)
    _, status, ru = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode:
        raise subprocess.CalledProcessError(proc.returncode, cmd)
    return {"wall_s": time.perf_counter() - t0, "user_s": ru.ru_utime, "sys_s": ru.ru_stime,
            "minor_faults": ru.ru_minflt, "max_rss_mb": ru.ru_maxrss / 1024}  # fmt: skip


FP32_BASELINE = "system-32-true"  # glibc's defaults and fp32: the training step before bf16 and the allocator


def step_child(mode: str, repeats: int, tmp: Path) -> dict:
    allocator, precision = ("system", "32-true") if mode == FP32_BASELINE else (mode, "bf16-mixed")
    out = tmp / f"step_{mode}_{time.monotonic_ns()}.json"
    cmd = [sys.executable, "experiments/bench_train_step.py", "--models", "deformable", "--precisions", precision,
           "--repeats", str(repeats), "--lightning-steps", "0", "--override", f"cpu_allocator={allocator}",
           "--out", str(out)]  # fmt: skip
    row = run_child(cmd)
    res = json.loads(out.read_text())["results"][f"deformable/{precision}"]
    row["step_wall_s"], row["step_cpu_s"] = res["wall_s"]["step"], res["cpu_s"]["step"]
    row["backward_cpu_s"] = res["cpu_s"]["backward"]
    return row


def train_child(mode: str, run_root: Path) -> dict:
    run_dir = run_root / f"train_{mode}_{time.monotonic_ns()}"
    row = run_child([sys.executable, "-m", "bevpr.train", f"cpu_allocator={mode}", f"hydra.run.dir={run_dir}"])
    summary = json.loads((run_dir / "test_summary.json").read_text())
    session = next(iter(summary["sessions"]))
    r1 = summary["sessions"][session]["R@1"]
    row["test_R@1"] = {"k": r1["k"], "n": r1["n"]}  # not a median: listed per child
    row["run_dir"] = str(run_dir)
    return row


def _ratios(rows: list[dict]) -> dict:
    out = {}
    keys = [k for k, v in rows[0].items() if isinstance(v, (int, float)) and k != "pair"]
    modes = list(dict.fromkeys(r["mode"] for r in rows))
    for k in keys:
        med = {m: statistics.median(r[k] for r in rows if r["mode"] == m) for m in modes}
        out[k] = {**med, "reuse_over_system": med["reuse"] / med["system"] if med["system"] else None}
        if FP32_BASELINE in med:  # the default (bf16-mixed, reuse) against fp32 with glibc's defaults
            base = med[FP32_BASELINE]
            out[k]["reuse_over_system_32_true"] = med["reuse"] / base if base else None
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--pairs", type=int, default=2, help="children per allocator in each measurement")
    p.add_argument("--repeats", type=int, default=5, help="steps per step-bench child")
    p.add_argument("--train", action="store_true", help="also time whole default trainings (about 5 min each)")
    p.add_argument("--fp32-baseline", action="store_true",
                   help=f"step measurement: a third child per pair, '{FP32_BASELINE}' (fp32, glibc's defaults)")  # fmt: skip
    p.add_argument("--run-root", type=Path, default=ROOT / "outputs" / "bench_allocator")
    p.add_argument("--out", type=Path, default=ROOT / "experiments" / "results" / "cpu_allocator.json")
    args = p.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True)
    doc = {"command": "python " + " ".join([Path(sys.argv[0]).as_posix(), *sys.argv[1:]]),
           "commit": commit.stdout.strip(), "cpu_count": os.cpu_count(), "load_average_start": os.getloadavg(),
           "cpu": {"model": cpu_model(), "bf16": cpu_bf16_path()[1]},
           "method": "child processes, one per mode in turn, repeated --pairs times; medians per mode"}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        rows = []
        step_modes = (*MODES, FP32_BASELINE) if args.fp32_baseline else MODES
        for i in range(args.pairs):
            for mode in step_modes:
                rows.append({"pair": i, "mode": mode, **step_child(mode, args.repeats, Path(tmp))})
                print(f"step  {mode:6s} {rows[-1]}", flush=True)
        doc["step"] = {"children": rows, "medians": _ratios(rows)}
    if args.train:
        rows = []
        for i in range(args.pairs):
            for mode in MODES:
                rows.append({"pair": i, "mode": mode, **train_child(mode, args.run_root)})
                print(f"train {mode:6s} {rows[-1]}", flush=True)
        doc["train"] = {"children": rows, "medians": _ratios(rows)}
    doc["load_average_end"] = os.getloadavg()
    atomic_write_text(args.out, json.dumps(doc, indent=1))
    for name in ("step", "train"):
        if name in doc:
            for k, v in doc[name]["medians"].items():
                print(f"{name}: {k}: " + ", ".join(f"{m} {x:.4g}" for m, x in v.items() if x is not None))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
