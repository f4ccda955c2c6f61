"""ResNet-18 (from scratch) vs the tiny CNN at equal training wall time: val R@1, paired per seed.

Every (seed, backbone) trains the default model (deformable + DFT, ``precision=auto``) with the same
``trainer.max_time`` cap and no epoch limit, then ``bevpr.evaluate split=val`` scores the best
checkpoint on the val queries (``val_queries.csv``). Runs are interleaved (seed 0 tiny, seed 0
resnet18, seed 1 tiny, ...) so load from other processes hits both alike. Resumable: each finished
run appends one JSON line to ``--results`` (a run already there is skipped), so an interrupted study
goes on where it stopped. At the end (and after each seed pair) it prints, per seed, the exact McNemar
test on the same val queries (``bevpr.evaluation.statistics.mcnemar_exact``) and writes the summary
next to the results file (``<results>.summary.json``).

Resuming never mixes recipes: before any training starts, each backbone's planned run is composed as
``bevpr.train`` will run it here (``precision`` resolved on this machine) and compared with the
``config.yaml`` of that backbone's first run already in the results file, or of the other backbone's where it has
none yet, all but the ``backbone.*`` keys (:func:`bevpr.study.recipe.drift_from`: seed and paths left out). A
changed default since those runs (gradient clipping, spectrum centring, another CPU's ``precision=auto``) stops
the script with the differing keys; restate their values with ``--override``.
Each finished run's ``config.yaml`` and ``train.log`` are archived under ``--archive/<backbone>-seed<S>/``.
The committed runs (``experiments/results/backbone_budget.jsonl``) predate the clipping and centring defaults
and ran in bf16: ``--override trainer.gradient_clip_val=null model.spectrum_centring=false precision=bf16-mixed``
reproduces their recipe.

Equal wall time is only fair on an otherwise idle machine: the CPU seconds of each run are recorded
too, with the load average.

    python experiments/backbone_budget.py --seeds 0 1 2 --max-time 00:00:08:00 [--override data.world.size=...]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from bevpr.data.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]


def _child_cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _commit() -> str:
    try:
        return subprocess.check_output(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True).strip()
    except Exception:  # pragma: no cover
        return "unknown"


def done_runs(path: Path) -> dict[tuple[int, str], dict]:
    if not path.is_file():
        return {}
    out = {}
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            out[(int(r["seed"]), r["backbone"])] = r
    return out


def train_overrides(backbone: str, seed: int, args) -> list[str]:
    """The ``bevpr.train`` overrides of one run (without ``hydra.run.dir``)."""
    return [f"backbone={backbone}", f"seed={seed}", f"trainer.max_time={args.max_time}", "trainer.max_epochs=1000",
            "test_after_fit=false", *args.override]  # fmt: skip


def reference_config(rows: dict[tuple[int, str], dict], backbone: str, archive: Path) -> Path | None:
    """The config.yaml of ``backbone``'s first finished run (lowest seed): its run folder's, else the archived copy
    ``archive/<backbone>-seed<S>/config.yaml``; None when there is no finished run or neither file exists."""
    for seed, name in sorted(rows):
        if name != backbone:
            continue
        for path in (Path(rows[seed, name]["run_dir"]) / "config.yaml", archive / f"{name}-seed{seed}" / "config.yaml"):
            if path.is_file():
                return path
    return None


def recipe_drift(rows: dict[tuple[int, str], dict], backbone: str, seed: int, args) -> list[str]:
    """``<reference config>: key: <now> (now) vs <then>`` for every recipe key where the planned run of
    (``backbone``, ``seed``) would differ from the runs already in the results; empty if none. The reference is
    that backbone's first finished run; a backbone with none yet is held to the other backbone's runs, all but
    the ``backbone.*`` keys (the two arms of a pair must differ in the backbone only)."""
    from bevpr.study.recipe import drift_from

    overrides = tuple(train_overrides(backbone, seed, args))
    ref = reference_config(rows, backbone, args.archive)
    if ref is not None:
        return drift_from(ref, overrides)
    others = sorted({name for _, name in rows if name != backbone})
    ref = next((r for r in (reference_config(rows, o, args.archive) for o in others) if r), None)
    return [] if ref is None else drift_from(ref, overrides, ignore=("backbone.",))


def archive_run(run_dir: Path, dest: Path) -> None:
    """Copy the run's config.yaml and train.log to ``dest`` (each through a temporary file and a rename)."""
    dest.mkdir(parents=True, exist_ok=True)
    for name in ("config.yaml", "train.log"):
        if (run_dir / name).is_file():
            tmp = dest / f".{name}.tmp"
            shutil.copyfile(run_dir / name, tmp)
            os.replace(tmp, dest / name)


def run_one(backbone: str, seed: int, args) -> dict:
    run_dir = args.root / f"{backbone}-seed{seed}"
    py = sys.executable
    train = [py, "-m", "bevpr.train", *train_overrides(backbone, seed, args), f"hydra.run.dir={run_dir}"]
    evaluate = [py, "-m", "bevpr.evaluate", f"ckpt_path={run_dir}/checkpoints/best.ckpt", "split=val",
                f"hydra.run.dir={run_dir}/val"]  # fmt: skip
    load0 = os.getloadavg()
    t0, c0 = time.perf_counter(), _child_cpu_s()
    subprocess.run(train, cwd=ROOT, check=True)
    train_wall, train_cpu = time.perf_counter() - t0, _child_cpu_s() - c0
    subprocess.run(evaluate, cwd=ROOT, check=True)
    from bevpr.reporting.run_files import read_query_table

    table = read_query_table(run_dir / "val" / "val_queries.csv")
    session = next(iter(table.sessions))
    ids, hits = table.hits(session, 1)
    cfg_text = (run_dir / "config.yaml").read_text()
    precision = next((ln.split(":", 1)[1].strip() for ln in cfg_text.splitlines() if ln.startswith("precision:")), "?")
    return {
        "backbone": backbone, "seed": seed, "session": session, "val_R@1_k": int(hits.sum()), "val_R@1_n": int(hits.size),
        "val_R@1": float(hits.mean()) if hits.size else float("nan"), "query_ids": ids.tolist(),
        "hits": hits.astype(int).tolist(), "train_wall_s": train_wall, "train_cpu_s": train_cpu,
        "max_time": args.max_time, "precision": precision, "load_average_start": list(load0),
        "load_average_end": list(os.getloadavg()), "run_dir": str(run_dir), "commit": _commit(),
        "command": " ".join(train[1:]),
    }  # fmt: skip


def summarize(results: dict[tuple[int, str], dict], a: str, b: str) -> dict:
    from bevpr.evaluation.statistics import mcnemar_exact, wilson_interval

    per_seed = []
    for seed in sorted({s for s, _ in results}):
        ra, rb = results.get((seed, a)), results.get((seed, b))
        if not (ra and rb):
            continue
        if ra["query_ids"] != rb["query_ids"]:
            raise ValueError(f"seed {seed}: {a} and {b} were evaluated on different val queries")
        m = mcnemar_exact(np.array(ra["hits"], bool), np.array(rb["hits"], bool))
        per_seed.append({"seed": seed, f"{a}_R@1": f"{ra['val_R@1_k']}/{ra['val_R@1_n']}",
                         f"{b}_R@1": f"{rb['val_R@1_k']}/{rb['val_R@1_n']}", **m})  # fmt: skip
    side = {}
    for name in (a, b):
        rs = [r for (_, n), r in results.items() if n == name]
        k, n = sum(r["val_R@1_k"] for r in rs), sum(r["val_R@1_n"] for r in rs)
        side[name] = {"runs": len(rs), "R@1_pooled": f"{k}/{n}", "wilson95": wilson_interval(k, n) if n else None,
                      "per_seed_R@1": [r["val_R@1"] for r in rs]}  # fmt: skip
    return {"a": a, "b": b, "per_seed_mcnemar": per_seed, "sides": side,
            "note": "exact McNemar per seed on the same val queries; 'a_only' = queries only A localizes"}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--backbones", nargs=2, default=["tiny", "resnet18"])
    p.add_argument("--max-time", default="00:00:08:00", help="trainer.max_time (DD:HH:MM:SS) of every run")
    p.add_argument("--override", nargs="*", default=[], help="extra train overrides (e.g. a data world)")
    p.add_argument("--root", type=Path, default=ROOT / "outputs" / "backbone_budget")
    p.add_argument("--results", type=Path, default=ROOT / "experiments" / "results" / "backbone_budget.jsonl")
    p.add_argument("--archive", type=Path, default=None,
                   help="where each run's config.yaml and train.log are kept (default: "
                        "experiments/results/runs/<results file's stem>)")  # fmt: skip
    args = p.parse_args(argv)
    if args.archive is None:
        args.archive = ROOT / "experiments" / "results" / "runs" / args.results.stem
    args.results.parent.mkdir(parents=True, exist_ok=True)
    a, b = args.backbones
    rows = done_runs(args.results)
    todo = [(seed, name) for seed in args.seeds for name in (a, b) if (seed, name) not in rows]
    drift = [line for name in dict.fromkeys(n for _, n in todo)
             for line in recipe_drift(rows, name, next(s for s, n in todo if n == name), args)]  # fmt: skip
    if drift:
        print(f"{args.results}: the runs to add would train another recipe than the runs already there:\n  "
              + "\n  ".join(drift) + "\nrestate the earlier values with --override key=value (or use a new "
              "--results file); nothing was trained", file=sys.stderr)  # fmt: skip
        return 2
    for seed in args.seeds:
        for name in (a, b):
            if (seed, name) in done_runs(args.results):
                print(f"seed {seed} {name}: already in {args.results}, skipped")
                continue
            row = run_one(name, seed, args)
            archive_run(Path(row["run_dir"]), args.archive / f"{name}-seed{seed}")
            with open(args.results, "a") as f:  # one line per finished run: resumable
                f.write(json.dumps(row) + "\n")
            print(f"seed {seed} {name}: val R@1 {row['val_R@1_k']}/{row['val_R@1_n']} ({row['train_wall_s']:.0f} s)")
        summary = summarize(done_runs(args.results), a, b)
        atomic_write_text(args.results.with_suffix(".summary.json"), json.dumps(summary, indent=1))
        print(json.dumps(summary["per_seed_mcnemar"], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
