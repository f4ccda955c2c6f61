"""``python -m bevpr.study NAME [overrides ...]`` (``bevpr-study``): run one study and write its results.

    python -m bevpr.study vanilla_vs_deformable                 # train 3 seeds per arm, test, compare, report
    python -m bevpr.study vanilla_vs_deformable --dry-run       # the runs, their status and the budget left
    python -m bevpr.study robustness_deploy --report-only       # tables and plots from the finished runs
    python -m bevpr.study all --dry-run                         # every study (shared trainings counted once)
    python -m bevpr.study table2 --launcher submitit_slurm --jobs 24 trainer=gpu hydra.launcher.partition=gpu
    python -m bevpr.study vanilla_vs_deformable debug=fast      # extra overrides: every training (own folders)
    python -m bevpr.study training_length --only deformable_rgb_12ep:0   # one run (and its evaluations) first

Run folders live under ``--root`` (default ``outputs/studies``; shared by all studies, so a training two
studies define identically runs once); results go to ``--results`` (default ``experiments/results``).
An interrupted study is resumed by running the same command again.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bevpr.study.runner import budget_lines, run_all
from bevpr.study.spec import StudyError, expand_runs, list_studies, load_study, select_runs


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="bevpr.study",
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__,
    )
    ap.add_argument("name", help=f"a study of conf/study ({', '.join(list_studies())}), a YAML path, or 'all'")
    ap.add_argument("overrides", nargs="*", help="extra bevpr.train overrides for every training (key=value)")
    ap.add_argument("--dry-run", action="store_true", help="list the runs, their status and the budget; run nothing")
    ap.add_argument("--report-only", action="store_true", help="write the results from the finished runs only")
    ap.add_argument("--root", type=Path, default=Path("outputs/studies"), help="run folders (default outputs/studies)")
    ap.add_argument("--results", type=Path, default=Path("experiments/results"), help="where NAME.md/json/png go")
    ap.add_argument("--launcher", default=None, help="Hydra launcher for every run, e.g. submitit_slurm or slurm")
    ap.add_argument("--jobs", type=int, default=None, help="runs in flight at once (default 1; with --launcher 32)")
    ap.add_argument("--budget", type=Path, default=None, help="write the budget table (Markdown) here; run nothing")
    ap.add_argument("--stop-on-failure", action="store_true", help="stop at the first failed run")
    ap.add_argument(
        "--only",
        action="append",
        default=[],
        metavar="ARM[:SEED]",
        help="run (or list) only this arm, or one seed of it, with its evaluations; repeatable. The report still "
        "covers every finished run of the study",
    )
    return ap


def _exit_on_sigterm() -> None:
    """SIGTERM (``kill``, a scheduler's preemption) raises SystemExit, so that the runs in flight are stopped."""
    import signal

    def handler(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, handler)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    bad = [o for o in args.overrides if "=" not in o]
    if bad:
        print(f"bevpr.study: {bad}: overrides must be key=value", file=sys.stderr)
        return 2
    names = list_studies() if args.name == "all" else [args.name]
    try:
        studies = [load_study(n) for n in names]
    except StudyError as e:
        print(f"bevpr.study: {e}", file=sys.stderr)
        return 2
    jobs = args.jobs or (32 if args.launcher else 1)
    every = {st.name: expand_runs(st, args.root, tuple(args.overrides)) for st in studies}
    try:
        chosen = select_runs(studies, every, args.only)
    except StudyError as e:
        print(f"bevpr.study: {e}", file=sys.stderr)
        return 2
    cmd = " ".join(["python -m bevpr.study", *(argv if argv is not None else sys.argv[1:])])
    if args.budget:
        from bevpr.reporting.run_files import atomic_write_text
        from bevpr.study.budget import budget_markdown

        text = budget_markdown(studies, args.root, tuple(args.overrides), jobs)
        atomic_write_text(args.budget, f"<!-- written by: {cmd} -->\n{text}\n")
        print(text)
        return 0
    if args.dry_run:
        seen, total = set(), 0.0
        for st in studies:
            items = chosen[st.name]
            lines, left = budget_lines(items, jobs)
            new = [it for it in items if it.run_dir not in seen]
            seen |= {it.run_dir for it in items}
            _, new_left = budget_lines(new, jobs)
            total += new_left
            print(f"== {st.name}: {len(items)} runs, about {left:.0f} min left ({left / 60:.1f} h at {jobs} at a time)")
            print("\n".join(lines))
            if any(it.kind == "evaluate" for it in items):
                from bevpr.study.draws import plan_lines, render_plan

                print("\n".join(plan_lines(render_plan(items))))
        if len(studies) > 1:
            print(f"== all: about {total:.0f} min ({total / 60:.1f} h) left, shared runs counted once")
        return 0
    failed = 0
    _exit_on_sigterm()
    for st in studies:
        items = every[st.name]
        if not args.report_only:
            counts = run_all(chosen[st.name], args.launcher, jobs, keep_going=not args.stop_on_failure)
            failed += counts["failed"] + counts["blocked"]
        from bevpr.study.conclusions import fmt_p
        from bevpr.study.report import write_report

        doc = write_report(st, items, args.results, cmd)
        for c in [*doc["comparisons"], *doc["drops"]]:
            if "verdict" in c:
                print(
                    f"{st.name}: {c['verdict']} ({c['metric']} {100 * c['bootstrap']['diff']:+.1f} points, p Holm {fmt_p(c['p_holm'])})"
                )
        print(f"{st.name}: wrote {args.results / st.name}.md, .json, .png")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
