"""Regenerate the measured figures of docs/localization.md and docs/maps.md from the committed results.

Each block sits between ``<!-- loc: NAME -->`` and ``<!-- /loc -->``; NAME is one of ``pose_summary``
and ``rerank_sessions`` (experiments/localization_results.json) or ``scale_summary``
(experiments/results/bench_scale.json). A missing results file renders as a line saying so.

    python experiments/localization_docs.py [--check]     # --check: exit 1 when a doc is out of date
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "docs" / "localization.md", ROOT / "docs" / "maps.md"]
LOC = ROOT / "experiments" / "localization_results.json"
SCALE = ROOT / "experiments" / "results" / "bench_scale.json"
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


BUILDERS = {"pose_summary": pose_summary, "rerank_sessions": rerank_sessions, "scale_summary": scale_summary}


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
                doc.write_text(new)
    if a.check and stale:
        print("out of date:", ", ".join(stale), "(run python experiments/localization_docs.py)")
        sys.exit(1)


if __name__ == "__main__":
    main()
