"""A study's results files: ``experiments/results/NAME.json`` (bevpr results schema plus the study's
comparisons, runs and provenance), ``NAME.md`` (tables, verdicts) and ``NAME.png`` (plots)."""

from __future__ import annotations

import json
import logging
import os
import platform
from pathlib import Path

import numpy as np
import yaml

from bevpr.reporting.results import format_recall, results_doc, write_results
from bevpr.reporting.run_files import MissingColumn, atomic_write_text
from bevpr.study.analysis import (
    ALPHA,
    comparisons,
    drops,
    read_columns,
    recall_metric,
    recall_vs_radius,
    run_index,
    side_hits,
    yaw_stats,
)
from bevpr.study.conclusions import conclusion_paragraph, drops_markdown, fmt_p
from bevpr.study.runner import read_record, run_status
from bevpr.study.spec import RunItem, Study

log = logging.getLogger(__name__)


def machine() -> dict:
    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    return {
        "host": platform.node(),
        "cpu": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "gpu": gpu,
        "torch": torch.__version__,
        "python": platform.python_version(),
    }


def run_precision(item: RunItem) -> str | None:
    """The precision a finished run evaluated at, as resolved (``test_summary.json``: ``bf16-mixed``, ``32-true``;
    a config's ``auto`` is not an answer), else the run's config value, else None."""
    summary = item.run_dir / "test_summary.json"
    try:
        p = json.loads(summary.read_text()).get("precision") if summary.is_file() else None
    except (json.JSONDecodeError, AttributeError):
        p = None
    if p:
        return str(p)
    cfg = item.run_dir / "config.yaml"
    if cfg.is_file():
        c = yaml.safe_load(cfg.read_text()) or {}
        v = c.get("precision") or (c.get("trainer") or {}).get("precision")
        return None if v in (None, "auto") else str(v)
    return None


def _precisions(items: list[RunItem]) -> list[str]:
    return sorted({p for it in items if run_status(it) == "done" and (p := run_precision(it))})


def table_rows(study: Study, index: dict) -> tuple[list[dict], list[str]]:
    """Results rows (one per arm x table entry) and the entries with no finished run."""
    rows, missing = [], []
    yaw_metrics = list({c.metric.label: c.metric for c in study.comparisons if c.metric.yaw_max_deg}.values())
    for ev, sess in study.table:
        for arm in study.arms:
            r1 = side_hits(study, index, arm, ev, sess, 1)
            if r1 is None:
                missing.append(f"{arm} {ev}:{sess}")
                continue
            r5 = side_hits(study, index, arm, ev, sess, 5, ref_ids=r1.ids)
            seeds = sorted({s for s, _ in r1.keys if s is not None})
            metrics = {"R@1": recall_metric(r1), "R@5": recall_metric(r5)}
            for m in yaw_metrics:  # the yaw<D metrics the study's comparisons test, for the README's columns
                try:
                    sh = side_hits(study, index, arm, ev, sess, 1, r1.ids, r1.xy, yaw_max_deg=m.yaw_max_deg)
                except MissingColumn:  # a run without yaw errors: the row has no such column
                    continue
                metrics[m.label] = recall_metric(sh)
            rows.append(
                {"label": arm, "session": sess, "seeds": seeds, "extra": {"evaluation": ev}, "metrics": metrics}
            )
    return rows, missing


def extras(study: Study, index: dict) -> dict:
    """Yaw quartiles and R@5 vs revisit radius per arm (main session of the training's own test)."""
    out = {"yaw": {}, "radius": {}}
    for arm in study.arms:
        runs = [it for (a, _, e), it in index.items() if a == arm and e == "test" and run_status(it) == "done"]
        yaws, curves = [], []
        for it in runs:
            cols = read_columns(it.run_dir / "test_queries.csv", "query")
            if np.isfinite(cols["yaw_err_deg"]).any():
                yaws.append({"seed": it.seed, **yaw_stats(cols)})
            if study.plot == "radius":
                curves.append({"seed": it.seed, "curve": recall_vs_radius(cols, study.radii, 5)})
        if yaws:
            out["yaw"][arm] = yaws
        if curves:
            out["radius"][arm] = curves
    return out


def _pct(v: float) -> str:
    return f"{100 * v:.1f}"


def comparisons_markdown(comps: list[dict]) -> str:
    head = (
        "| A | B | metric | queries | A | B | A - B [95% paired bootstrap] | p | p Holm | McNemar p <= 0.05 "
        "| McNemar per run (A only / B only, p) | verdict (Holm, 5%) |"
    )
    lines = [head, "|" + "---|" * 12]
    for c in comps:
        if c.get("missing"):
            why = f"not comparable: {c['error']}" if c.get("error") else "not run yet"
            lines.append(f"| {c['a']} | {c['b']} | - | - | - | - | - | - | - | - | - | {why} |")
            continue
        bs = c["bootstrap"]
        mc = "; ".join(f"{m['a_only']}/{m['b_only']}, {m['p']:.2g}" for m in c["mcnemar"])
        lines.append(
            f"| {c['a']} | {c['b']} | {c['metric']} | {c['n_queries']} | {_pct(c['a_recall'])} | {_pct(c['b_recall'])} | "
            f"{100 * bs['diff']:+.1f} [{100 * bs['low']:+.1f}, {100 * bs['high']:+.1f}] | {fmt_p(bs['p'])} | "
            f"{fmt_p(c['p_holm'])} | {c['mcnemar_significant']} | {mc} | **{c['verdict']}** |"
        )
    return "\n".join(lines)


def recall_markdown(rows: list[dict]) -> str:
    lines = [
        "| arm | evaluation | session | R@1 | R@5 | R@1 per run: k/n [95% Wilson] |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        m1 = r["metrics"]["R@1"]
        per = "; ".join(
            f"{k}/{m1['n']} [{_pct(lo)}, {_pct(hi)}]" for k, (lo, hi) in zip(m1["k_per_run"], m1["wilson_per_run"])
        )
        lines.append(
            f"| {r['label']} | {r['extra']['evaluation']} | {r['session']} | {format_recall(m1)} | "
            f"{format_recall(r['metrics']['R@5'])} | {per} |"
        )
    return "\n".join(lines)


def yaw_markdown(yaw: dict) -> str:
    lines = [
        "| arm | seed | yaw error p25 / p50 / p75 (deg, top-1 correct) | localized with yaw error < 5 deg (k/n) |",
        "|---|---|---|---|",
    ]
    for arm, per in yaw.items():
        for y in per:
            lines.append(
                f"| {arm} | {y['seed']} | {y['p25']:.2f} / {y['p50']:.2f} / {y['p75']:.2f} | "
                f"{_pct(y['k_under'] / max(1, y['n']))} ({y['k_under']}/{y['n']}) |"
            )
    return "\n".join(lines)


def radius_markdown(radius: dict) -> str:
    """R@5 per revisit radius and arm, pooled over the arm's runs: k/n (%), k and n summed over the seeds (a query
    is evaluated at radius r iff its nearest database frame is within r)."""
    radii = sorted({p["radius_m"] for per in radius.values() for c in per for p in c["curve"]})
    lines = ["| arm | runs | " + " | ".join(f"{r:g} m" for r in radii) + " |", "|---|---|" + "---|" * len(radii)]
    for arm, per in radius.items():
        k = {r: 0 for r in radii}
        n = {r: 0 for r in radii}
        for c in per:
            for p in c["curve"]:
                k[p["radius_m"]] += p["k"]
                n[p["radius_m"]] += p["n"]
        cells = [f"{_pct(k[r] / n[r])} ({k[r]}/{n[r]})" if n[r] else "-" for r in radii]
        lines.append(f"| {arm} | {len(per)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def runs_markdown(runs: list[dict]) -> str:
    lines = ["| run | kind | status | wall time | precision | commit |", "|---|---|---|---|---|---|"]
    for r in runs:
        wall = f"{r['wall_s'] / 60:.1f} min" if r.get("wall_s") else "-"
        if r.get("resumed") and r.get("wall_s"):
            wall += " (resumed: its last part only)"
        lines.append(
            f"| {r['label']} | {r['kind']} | {r['status']} | {wall} | {r.get('precision') or '-'} | "
            f"{r.get('commit') or '-'} |"
        )
    return "\n".join(lines)


def write_report(study: Study, items: list[RunItem], out_dir: Path, command: str) -> dict:
    """Write ``NAME.json``, ``NAME.md`` and ``NAME.png`` under ``out_dir`` from the finished runs."""
    index = run_index(items)
    rows, missing = table_rows(study, index)
    comps = comparisons(study, index)
    robust = drops(study, index)
    ext = extras(study, index)
    runs = []
    wall = 0.0
    for it in items:
        rec = read_record(it) or {}
        wall += float(rec.get("wall_s") or 0.0)
        st = run_status(it)
        runs.append(
            {
                "label": it.label,
                "kind": it.kind,
                "dir": str(it.run_dir),
                "status": st,
                "wall_s": rec.get("wall_s"),
                "resumed": bool(rec.get("resumed")),
                "commit": rec.get("commit"),
                "precision": run_precision(it) if st == "done" else None,
            }
        )
    n_done = sum(r["status"] == "done" for r in runs)
    conclusion = conclusion_paragraph(comps, robust, n_done, len(runs))
    note = (
        f"{study.question} Trained with {' '.join(study.common) or 'the default recipe'} (per arm below); "
        f"{n_done}/{len(runs)} runs done."
    )
    doc = results_doc(study.title, rows, note=note, command=command)
    doc.update(
        {
            "study": study.name,
            "paper": study.paper,
            "seeds": list(study.seeds),
            "arms": {a.name: {"kind": a.kind, "train": list(a.overrides)} for a in study.arms.values()},
            "evaluations": {e.name: list(e.overrides) for e in study.evaluations.values()},
            "precision": _precisions(items),
            "machine": machine(),
            "wall_time_s": wall,
            "runs": runs,
            "comparisons": comps,
            "drops": robust,
            "conclusion": conclusion,
            "run_commits": sorted({r["commit"] for r in runs if r["commit"]}),
            "alpha": ALPHA,
            "missing": missing,
            **ext,
        }
    )
    out_dir = Path(out_dir)
    write_results(out_dir / f"{study.name}.json", doc)
    md = [
        f"# {study.title}",
        "",
        f"Paper: `{study.paper}`. {study.question}",
        "",
        f"Runs done: {n_done}/{len(runs)}; seeds {list(study.seeds)}; precision {', '.join(doc['precision']) or '?'}; "
        f"machine {doc['machine']['host']} ({doc['machine']['cpu_count']} CPUs, GPU {doc['machine']['gpu']}); "
        f"wall time of the runs {wall / 3600:.2f} h. Runs made at commit(s) "
        f"{', '.join(f'`{c}`' for c in doc['run_commits']) or '?'}; report at `{doc['commit']}`; command: `{command}`.",
        "",
        "## Conclusion",
        "",
        conclusion,
        "",
        "## Recall",
        "",
        recall_markdown(rows) if rows else "(no finished run yet)",
        "",
        "Recall in % of the evaluated queries, mean +- std over the runs (seeds; seeds x fault draws for pooled "
        "evaluations), (k/n) the run-mean count, [lo, hi] the 95% place-level bootstrap interval (10 m cells, runs "
        "resampled too).",
    ]
    if comps:
        md += [
            "",
            "## Comparisons",
            "",
            comparisons_markdown(comps),
            "",
            "The verdict is worded from the test: 'A beats B' only where the paired place-level bootstrap of the "
            "difference of the comparison's metric (R@n; yaw<D: top-1 correct with a relative yaw error under D deg, "
            f"in % of the evaluated queries), Holm-adjusted over the {len([c for c in comps if not c.get('missing')])} comparisons "
            f"of this table, gives p <= {ALPHA}. McNemar: exact test per run pair (same seed and evaluation).",
        ]
    if robust:
        md += [
            "",
            "## Robustness (loss from clean to faulty)",
            "",
            drops_markdown(robust),
            "",
            "Change = faulty - clean R@1 of the same models (per seed; the faulty runs of a seed averaged over its "
            "fault draws), in points, with its 95% paired place-level bootstrap interval. A's change - B's > 0: A loses "
            f"less. p: paired bootstrap, Holm-adjusted over the {len([d for d in robust if not d.get('missing')])} "
            "rows of this table. McNemar: exact test of each faulty run against its seed's clean run, runs with "
            "p <= 0.05.",
        ]
    if ext["yaw"]:
        md += ["", "## Yaw", "", yaw_markdown(ext["yaw"])]
    if ext["radius"]:
        md += ["", "## R@5 vs revisit radius", "", radius_markdown(ext["radius"]), "",
               "R@5 in % (k/n summed over the arm's runs) of the queries whose nearest database frame lies within the "
               "radius; a query counts when one of its top 5 retrieved frames lies within it."]  # fmt: skip
    md += ["", "## Runs", "", runs_markdown(runs)]
    if missing:
        md += ["", "## Not run yet", "", *[f"- {m}" for m in missing]]
    atomic_write_text(out_dir / f"{study.name}.md", "\n".join(md) + "\n")
    try:
        from bevpr.study.plots import plot_study

        plot_study(study, doc, index, out_dir / f"{study.name}.png")
    except ImportError as e:
        log.warning("no plot (%s): pip install matplotlib", e)
    return doc
