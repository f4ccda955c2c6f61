"""``python -m bevpr.reporting.table [outputs/train ...]``: Markdown tables of tested runs.

Default: runs that differ only in their seed are one row per query session: recall as mean +- std over
the seeds, the seed-mean count k/n, and the 95% place-level bootstrap interval (places and seeds
resampled); a single seed shows k/n and its bootstrap interval (the Wilson interval is in the JSON).
``--json FILE`` writes the same table as a results file (``experiments/results/``, read by
``python -m bevpr.reporting.readme``). ``--runs`` prints the older one-row-per-run table.

    python -m bevpr.reporting.table outputs/train/multirun/<time> --json experiments/results/default.json
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np
import yaml

from bevpr.evaluation.statistics import block_bootstrap_interval, place_blocks, wilson_interval
from bevpr.reporting.results import DEFAULT_COLUMNS, markdown_table, results_doc, write_results
from bevpr.reporting.run_files import BLOCK_M
from bevpr.reporting.runs import Run, aligned_hits, find_runs, group_key

COLUMNS = ["test/R@1", "test/R@5", "test/R@1%", "test/R@1_at_5m", "test/R@1_at_20m", "test/yaw_err_p50"]


def _short(target: str | None) -> str:
    return "none" if not target else str(target).rsplit(".", 1)[-1]


def collect(roots: list[Path]) -> list[dict]:
    """One row per run folder holding ``test_metrics.json``: config choices and main-session metrics."""
    rows = []
    for root in roots:
        for mf in sorted(Path(root).rglob("test_metrics.json")):
            run = mf.parent
            m = json.loads(mf.read_text())
            cfg = yaml.safe_load((run / "config.yaml").read_text()) if (run / "config.yaml").is_file() else {}
            wait = json.loads((run / "data_wait.json").read_text()) if (run / "data_wait.json").is_file() else {}
            rows.append(
                {
                    "run": str(run),
                    "encoder": _short(cfg.get("encoder", {}).get("_target_")),
                    "backbone": cfg.get("backbone", {}).get("name", "?"),
                    "aggregator": _short(cfg.get("aggregator", {}).get("_target_")),
                    "fusion": _short(cfg.get("fusion", {}).get("_target_")),
                    "seed": cfg.get("seed", ""),
                    "precision": cfg.get("precision", "32-true"),  # runs before the key were fp32
                    "epochs": cfg.get("trainer", {}).get("max_epochs", ""),
                    **{k: m.get(k) for k in COLUMNS},
                    "data_wait": wait.get("data_wait_share"),
                }
            )
    return rows


def markdown(rows: list[dict]) -> str:
    if not rows:
        return "(no runs with test_metrics.json)"
    keys = list(rows[0])
    fmt = lambda v: "" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v))  # noqa: E731
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(fmt(r[k]) for k in keys) + " |" for r in rows]
    return "\n".join(lines)


def _recall_n(key: str) -> int | None:
    """N of an ``R@N`` key at the revisit radius (None for other keys: R@1%, per-radius)."""
    head = key[2:] if key.startswith("R@") else ""
    return int(head) if head.isdigit() else None


def seed_stats(hits: np.ndarray, xy: np.ndarray, n_boot: int = 2000) -> dict:
    """Recall statistics of (S, M) hits over S seeds on M evaluated queries at positions xy (M, 2)."""
    r = hits.mean(1)
    S, M = hits.shape
    k = float(hits.sum(1).mean())
    return {
        "value": float(r.mean()),
        "std": float(r.std(ddof=1)) if S > 1 else None,
        "k": int(k) if S == 1 else k,
        "n": int(M),
        "n_seeds": int(S),
        "wilson": list(wilson_interval(int(k), M)) if S == 1 else None,
        "block": list(block_bootstrap_interval(hits, place_blocks(xy, BLOCK_M), n_boot=n_boot)),
    }


def aggregate(runs: list[Run], metrics=DEFAULT_COLUMNS, label_of=None) -> list[dict]:
    """Results rows: one per (group of runs differing only in seed, query session)."""
    groups: dict[str, list[Run]] = {}
    for r in runs:
        groups.setdefault(group_key(r), []).append(r)
    rows = []
    for members in groups.values():
        members = sorted(members, key=lambda r: (r.seed is None, r.seed, str(r.path)))
        label = label_of(members[0]) if label_of else members[0].label
        for session in members[0].table.sessions:
            if not all(session in m.table.sessions for m in members):
                continue
            out = {}
            for key in metrics:
                n = _recall_n(key)
                if n is None:
                    continue  # R@1% and per-radius recalls come from the runs' summaries
                hits, xy = aligned_hits(members, session, n)
                out[key] = seed_stats(hits, xy)
            out.update(_summary_metrics(members, session, [k for k in metrics if _recall_n(k) is None]))
            seeds = [m.seed for m in members]
            rows.append({"label": label, "session": session, "seeds": seeds, "extra": {}, "metrics": out})
    return rows


def _summary_metrics(members: list[Run], session: str, keys: list[str]) -> dict:
    """R@1%, R@1_at_<r>m, ... from ``test_summary.json`` (one seed: as written; several: mean +- std)."""
    sums = []
    for m in members:
        f = m.path / "test_summary.json"
        if f.is_file():
            sums.append(json.loads(f.read_text())["sessions"].get(session, {}))
    out = {}
    for key in keys:
        vals = [s[key] for s in sums if key in s]
        if len(vals) != len(members) or not vals:
            continue
        if len(vals) == 1:
            out[key] = {**vals[0], "std": None, "n_seeds": 1}
        else:
            v = np.array([x["value"] for x in vals])
            ks = float(np.mean([x["k"] for x in vals]))
            out[key] = {"value": float(v.mean()), "std": float(v.std(ddof=1)), "k": ks, "n": vals[0]["n"]}
            out[key].update(n_seeds=len(vals), wilson=None, block=None, radius_m=vals[0].get("radius_m"))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("roots", nargs="*", default=["outputs/train"])
    ap.add_argument("--runs", action="store_true", help="one row per run (older table)")
    ap.add_argument("--json", type=Path, default=None, help="write the aggregated table as a results file")
    ap.add_argument("--title", default="Test recall per query session, mean +- std over seeds")
    ap.add_argument("--metrics", nargs="*", default=list(DEFAULT_COLUMNS))
    args = ap.parse_args(argv)
    roots = [Path(r) for r in args.roots]
    if args.runs:
        print(markdown(collect(roots)))
        return 0
    logging.basicConfig(level=logging.WARNING, format="bevpr.reporting.table: %(message)s")
    try:
        runs = [r for root in roots for r in find_runs(root, skip_unreadable=True)]
        rows = aggregate(runs, args.metrics)
    except (FileNotFoundError, ValueError) as e:  # QuerySetMismatch is a ValueError
        print(f"bevpr.reporting.table: {e}", file=sys.stderr)
        return 2
    argv_s = " ".join(argv if argv is not None else sys.argv[1:])
    doc = results_doc(args.title, rows, command=f"python -m bevpr.reporting.table {argv_s}")
    if args.json:
        write_results(args.json, doc)
    print(markdown_table(doc, args.metrics))
    return 0


if __name__ == "__main__":
    sys.exit(main())
