"""Regenerate the measured figures of docs/localization.md and docs/maps.md from the committed results.

Each block sits between ``<!-- loc: NAME -->`` and ``<!-- /loc -->``; NAME is one of ``pose_summary``
and ``rerank_sessions`` (experiments/localization_results.json), ``pose_bias``
(experiments/localization_pose_bias.json) or ``scale_summary`` (experiments/results/bench_scale.json). A missing results file renders as a line saying so.

    python experiments/localization_docs.py [--check]     # --check: exit 1 when a doc is out of date
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from bevpr.data.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "docs" / "localization.md", ROOT / "docs" / "maps.md"]
LOC = ROOT / "experiments" / "localization_results.json"
SCALE = ROOT / "experiments" / "results" / "bench_scale.json"
BIAS = ROOT / "experiments" / "localization_pose_bias.json"
BLOCK = re.compile(r"(<!-- loc: (?P<name>\w+) -->\n)(?P<body>.*?)(<!-- /loc -->)", re.S)


def _pct(c: dict) -> str:
    share = c.get("share", c.get("rate"))
    return f"{c['k']}/{c['n']} = {100 * share:.1f}% [{100 * c['ci95'][0]:.1f}, {100 * c['ci95'][1]:.1f}]"


def _load(p: Path) -> dict | None:
    return json.loads(p.read_text()) if p.is_file() else None


def pose_summary() -> str:
    out = _load(LOC)
    if out is None:
        return f"(no {LOC.relative_to(ROOT)})\n"
    v = out["variants"]
    x, r = v["pose_rerank_fused"]["test"], v["retrieval"]["test"]
    c, cr = x["correct_retrieval"], r["correct_retrieval"]
    sp = x["confidence"]["share_within_2m_5deg_at_precision"]
    t = out["timings_cpu_ms_per_query"]
    return (
        f"Measured (`{out['command']}`, commit {out['commit']}; `query` test region, "
        f"{x['queries']} queries, map `db` test region of {out['map']['frames']['test']} frames, settings chosen on val):\n\n"
        f"| | retrieval only | metric pose, re-ranked, fused (default) |\n|---|---|---|\n"
        f"| R@1 (2 m) | {_pct(r['R@1_chosen_frame_within_2m'])} | {_pct(x['R@1_chosen_frame_within_2m'])} |\n"
        f"| median position error, correct retrievals | {cr['median_position_error_m']:.3f} m | "
        f"{c['median_position_error_m']:.3f} m |\n"
        f"| median heading error, correct retrievals | {cr['median_heading_error_deg']:.2f} deg | "
        f"{c['median_heading_error_deg']:.2f} deg |\n"
        f"| within 2 m and 5 deg | {_pct(r['within_2m_5deg'])} | {_pct(x['within_2m_5deg'])} |\n"
        f"| share within 2 m and 5 deg at 90 / 95 / 99% precision | - | "
        + " / ".join(f"{100 * sp[k]['share']:.1f}%" for k in ("0.9", "0.95", "0.99"))
        + " |\n\n"
        f"CPU time per query on one thread: descriptor {t['descriptor']:.1f} ms, retrieval {t['retrieval']:.3f} ms, "
        f"pose for the top-{out['top_k']} {t['pose']:.2f} ms ({100 * t['pose_share_of_descriptor']:.0f}% of the "
        f"descriptor). Chosen on val: `{json.dumps(out['tuned_on_val']['pose'])}`.\n"
    )


def rerank_sessions() -> str:
    out = _load(LOC)
    if out is None or not out.get("sessions"):
        return f"(no per-session results in {LOC.relative_to(ROOT)})\n"
    lines = [
        "| session | R@1 top-1 | R@1 re-ranked | re-ranked only vs top-1 only, McNemar p |",
        "|---|---|---|---|",
    ]
    for s, x in out["sessions"].items():
        m = x["rerank_vs_top1_R@1"]
        lines.append(
            f"| {s} | {_pct(x['R@1_descriptor_top1_within_2m'])} | {_pct(x['R@1_chosen_frame_within_2m'])} | "
            f"{m['a_only']} vs {m['b_only']}, p = {m['p']:.2g} |"
        )
    return "\n".join(lines) + "\n"


def pose_bias() -> str:
    res = _load(BIAS)
    if res is None:
        return f"(no {BIAS.relative_to(ROOT)})\n"
    f2 = lambda v: f"{v[0]:.2f} / {v[1]:.2f}"  # noqa: E731
    lines = [
        f"Measured (`{res['command']}`; default `PoseConfig`; translation in the map frame's body axes, "
        "forward / left):",
        "",
        "| pairs | n | median error | slope of estimate on truth | LS gain truth on estimate | "
        "estimate along the true offset (median, offsets > 0.25 m) | median signed error |",
        "|---|---|---|---|---|---|---|",
    ]
    rows = [
        ("val", "query_vs_nearest_db", "val: query vs its nearest db frame"),
        ("val", "query_vs_nearest_db_minus_1.0_pattern", "val: same, image-independent pattern removed"),
        ("val", "db_i_vs_i_plus_1", "val: db frame i vs i + 1 (offset ~1 m forward)"),
        ("test", "query_vs_nearest_db", "test: query vs its nearest db frame"),
    ]
    for region, key, label in rows:
        x = res[region][key]
        lines.append(
            f"| {label} | {x['pairs']} | {x['median_error_m']:.3f} m | {f2(x['slope_est_on_true_inliers'])} | "
            f"{f2(x['lsq_gain_true_on_est_inliers'])} | {x['median_ratio_along_true_offset_above_0.25m']:.2f} | "
            f"{x['median_signed_error_m'][0]:+.3f} / {x['median_signed_error_m'][1]:+.3f} m |"
        )
    v, t = res["val"], res["test"]
    pv, pt = (
        v["nearest_db_frame_distance_percentiles_25_50_75_90_m"],
        t["nearest_db_frame_distance_percentiles_25_50_75_90_m"],
    )
    lines += [
        "",
        f"Distance of a query to its nearest map frame (25 / 50 / 75 / 90%): val {' / '.join(f'{d:.2f}' for d in pv)} m, "
        f"test {' / '.join(f'{d:.2f}' for d in pt)} m. Share of the map BEVs' energy in the per-cell mean "
        f"(image-independent pattern): val {100 * v['pattern_energy_share']:.0f}%, test {100 * t['pattern_energy_share']:.0f}%.",
        "",
        "Alternatives on val (median position error of correct retrievals, re-ranked and fused as the default):",
        "",
        "| variant | correct retrievals | median position error | median heading error |",
        "|---|---|---|---|",
    ]
    for name, x in v["pipeline_alternatives"].items():
        lines.append(
            f"| {name} | {x['correct_retrievals']} | {x['median_position_error_m']:.3f} m | "
            f"{x['median_heading_error_deg']:.2f} deg |"
        )
    return "\n".join(lines) + "\n"


def scale_summary() -> str:
    res = _load(SCALE)
    if res is None:
        return f"(no {SCALE.relative_to(ROOT)})\n"
    d = res["data"]
    lines = [
        f"Measured (`{res['command']}`, commit {res['commit'][:10]}; {d['places']:,} places of which "
        f"{d['real_map_frames']} real map frames, {d['queries']} queries, FAISS on "
        f"{res['machine']['faiss_threads']} threads; per index its fastest setting with top-1 = exact for >= 99% "
        "of the queries):",
        "",
        "| index | setting | single query, median ms | batched ms/query | RSS MB | top-1 = exact | build s |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in res["indexes"].items():
        rows = [s for s in r["query"]["settings"] if s.get("top1_equals_exact", {}).get("rate", 0) >= 0.99]
        if not rows:
            lines.append(f"| {name} | none reaches 99% | | | | | |")
            continue
        s = min(rows, key=lambda s: s["single_ms_median"])
        lines.append(
            f"| {name} | {s['tag']} | {s['single_ms_median']:.3f} | {s['batched_ms_per_query']:.3f} | "
            f"{s['mem_after_mb']['VmRSS']:.0f} | {_pct(s['top1_equals_exact'])} | {r['build']['build_s']:.0f} |"
        )
    exact = next(iter(res["indexes"].values()))["query"]["settings"][0]["r1"]["all"]
    lines += [
        "",
        f"R@1 (2 m) with exact search over the real map only: {_pct(res['r1_exact_real_map_only']['all'])}; "
        f"over all {d['places']:,} places: {_pct(exact)}.",
    ]
    return "\n".join(lines) + "\n"


BUILDERS = {
    "pose_summary": pose_summary,
    "rerank_sessions": rerank_sessions,
    "pose_bias": pose_bias,
    "scale_summary": scale_summary,
}


def render(text: str) -> str:
    def sub(m: re.Match) -> str:
        name = m.group("name")
        if name not in BUILDERS:
            raise SystemExit(f"unknown block '<!-- loc: {name} -->' (known: {sorted(BUILDERS)})")
        return m.group(1) + BUILDERS[name]() + m.group(4)

    return BLOCK.sub(sub, text)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if a doc differs from its regenerated form")
    a = ap.parse_args(argv)
    stale = []
    for doc in DOCS:
        old = doc.read_text()
        new = render(old)
        if new != old:
            stale.append(str(doc.relative_to(ROOT)))
            if not a.check:
                atomic_write_text(doc, new)
    if a.check and stale:
        print("out of date:", ", ".join(stale), "(run python experiments/localization_docs.py)")
        sys.exit(1)


if __name__ == "__main__":
    main()
