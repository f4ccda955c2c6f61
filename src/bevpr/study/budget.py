"""The budget table of the studies (``python -m bevpr.study all --budget experiments/studies/budget.md``).

Runs x minutes per run, per study and in total (the runs left: not done, plus the finished trainings whose
checkpoint is missing here while an evaluation still needs it); a training two studies define identically (same arm name
and overrides: the same run folder) is counted once, in the first study that needs it (studies in the order
given). Minutes are the measured mean of finished runs when there are some (``study_run.json``), else the
study file's per-arm figure, whose source is stated (``cost: measured (...)`` or an estimate).
"""

from __future__ import annotations

from pathlib import Path

from bevpr.study.runner import estimate_minutes, measured_minutes, retrainings, run_status
from bevpr.study.spec import Study, expand_runs


def budget_markdown(
    studies: list[Study], root: Path, extra: tuple[str, ...] = (), jobs: int = 1, renders: bool = True
) -> str:
    """The budget table (Markdown). ``renders``: add the synthetic test-region renders the evaluations need
    (:func:`bevpr.study.draws.render_plan`, at :data:`~bevpr.study.draws.RENDER_CPU_S_PER_FRAME` on 2 workers)."""
    from bevpr.study.draws import RENDER_CPU_S_PER_FRAME, render_plan

    seen: set[Path] = set()
    seen_units: set[Path] = set()
    retrained: set[Path] = set()
    arms: dict[tuple[str, float, str], list[str]] = {}
    rows, total, total_est = [], 0.0, 0.0
    for st in studies:
        items = expand_runs(st, root, extra)
        measured = measured_minutes(items)
        new = [it for it in items if it.run_dir not in seen]
        seen |= {it.run_dir for it in items}
        again = [it for it in retrainings(items) if it.run_dir not in retrained]  # checkpoint missing here
        retrained |= {it.run_dir for it in again}
        todo = [it for it in new if run_status(it) != "done"] + again  # again: done runs, so never in the first list
        mins = [(it, *estimate_minutes(it, measured)) for it in todo]
        units = [u for u in render_plan([it for it, *_ in mins]) if not u.cached and u.path not in seen_units]
        seen_units |= {u.path for u in units}
        frames = sum(u.frames for u in units) if renders else 0
        render_min = frames * RENDER_CPU_S_PER_FRAME / 60 / 2  # wall minutes, 2 render workers
        m_all = sum(m for _, m, _ in mins) + render_min
        m_est = sum(m for it, m, real in mins if not real and (it.kind != "train" or not _measured_arm(st, it.arm)))
        m_est += render_min
        total += m_all
        total_est += m_est
        n_train = sum(it.kind != "evaluate" for it in items)
        new_train = sum(it.kind != "evaluate" and run_status(it) != "done" for it in new) + len(again)
        new_eval = sum(it.kind == "evaluate" and run_status(it) != "done" for it in new)
        rows.append(
            f"| {st.name} | {n_train} | {len(items) - n_train} | {new_train} | "
            f"{new_eval} | {frames} ({render_min:.0f} min) | "
            f"{m_all / 60:.1f} | {m_est / 60:.1f} |"
        )
        for a in st.arms.values():
            arms.setdefault((a.name, a.minutes, a.cost), []).append(st.name)
    out = [
        "| study | trainings (runs) | evaluations (runs) | trainings left | evaluations left "
        "| frames to render (wall) | hours left on the 2-core machine (new runs) | of which from estimates |",
        "|---|---|---|---|---|---|---|---|",
        *rows,
        f"| **all** | | | | | | **{total / 60:.1f}** | {total_est / 60:.1f} |",
        "",
        f"Sequential on one machine ({jobs} run at a time): about {total / 60 / max(1, jobs):.1f} h.",
        "",
        "| arm | minutes per run | source | studies |",
        "|---|---|---|---|",
    ]
    out += [f"| {n} | {m:g} | {c} | {', '.join(s)} |" for (n, m, c), s in arms.items()]
    return "\n".join(out)


def _measured_arm(study: Study, arm: str) -> bool:
    return study.arms[arm].cost.startswith("measured")
