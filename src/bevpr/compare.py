"""``python -m bevpr.compare RUN_A RUN_B``: is A better than B on the same queries?

RUN_A / RUN_B are run folders (``test_queries.csv`` inside) or folders of runs (every tested run under it,
e.g. a multirun over seeds). Prints, per query session, both recalls, the paired place-level bootstrap
difference with its 95% interval and p-value (Holm-adjusted over sessions) and the exact McNemar test per
seed. Refuses runs evaluated on different queries (other world, sessions or radius).

    python -m bevpr.compare outputs/train/multirun/A outputs/train/multirun/B --session query night --n 1
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bevpr.reporting.compare import compare_runs, markdown
from bevpr.reporting.runs import QuerySetMismatch, find_runs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_a", type=Path)
    ap.add_argument("run_b", type=Path)
    ap.add_argument("--session", nargs="*", default=None, help="query sessions (default: all common ones)")
    ap.add_argument("--n", type=int, default=1, help="compare R@n (default 1)")
    ap.add_argument("--boot", type=int, default=10000, help="bootstrap resamples")
    ap.add_argument("--json", type=Path, default=None, help="also write the comparison here")
    args = ap.parse_args(argv)
    try:
        a, b = find_runs(args.run_a), find_runs(args.run_b)
        res = compare_runs(a, b, args.session, args.n, args.boot)
    except (FileNotFoundError, QuerySetMismatch, KeyError, ValueError) as e:
        print(f"bevpr.compare: {e}", file=sys.stderr)
        return 2
    print(f"A = {args.run_a} ({len(a)} run(s)), B = {args.run_b} ({len(b)} run(s))\n")
    print(markdown(res, "A", "B", args.n))
    if args.json:
        from bevpr.reporting.run_files import atomic_write_text

        atomic_write_text(args.json, json.dumps(res, indent=1))
    return 0


def console() -> None:
    """Console entry ``bevpr-compare``: user errors print one message (bevpr.cli.run_cli)."""
    from bevpr.cli import run_cli

    sys.exit(run_cli("bevpr-compare", main))


if __name__ == "__main__":
    console()
