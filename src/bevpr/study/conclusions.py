"""A study's conclusions, worded from its numbers: one paragraph that says, for every claim of the paper the
study tests (``claim: {paper, expect}`` on a comparison or a robustness comparison), whether it holds here, by
how much and with what confidence; and the robustness table (:func:`drops_markdown`).

A claim **holds** when the Holm-adjusted paired test rejects at 5% in the paper's direction, is **contradicted**
when it rejects in the other direction, and is **not confirmed** otherwise (the 95% interval is then quoted, so
the reader sees which differences the data rule out). ``expect: none`` (the paper finds no clear difference) is
**consistent** when the test does not reject. Nothing here is typed by hand: rerun the report to reword it.
"""

from __future__ import annotations

from collections.abc import Sequence

from bevpr.study.analysis import ALPHA

BOOT_P_FLOOR = 1e-4  # the bootstrap's resolution at 10000 resamples: a p of 0 means "below this"


def fmt_p(p: float) -> str:
    """A bootstrap p-value: ``< 0.0001`` for 0 (no resample on the far side), else 2 significant digits."""
    return f"< {BOOT_P_FLOOR:g}" if p == 0 else f"{p:.2g}"


def _pts(v: float) -> str:
    return f"{100 * v:+.1f}"


def _pct(v: float) -> str:
    return f"{100 * v:.1f}%"


def status(expect: str, diff: float, p_holm: float, alpha: float = ALPHA) -> str:
    """holds | contradicted | not confirmed (expect a / b); consistent | inconsistent (expect none)."""
    sig = p_holm <= alpha and diff != 0
    if expect == "none":
        return "inconsistent" if sig else "consistent"
    if not sig:
        return "not confirmed"
    return "holds" if (diff > 0) == (expect == "a") else "contradicted"


def _arm(text: str) -> str:
    return text.split(" (", 1)[0]


def _where(c: dict) -> str:
    """``test:query`` / ``fault_d*:rot2deg`` of a comparison's A side (what the row is evaluated on)."""
    return c["a"].split(" (", 1)[1].rstrip(")") if " (" in c["a"] else ""


def _eq(p: float) -> str:
    t = fmt_p(p)
    return t if t.startswith("<") else f"= {t}"


def _comparison_clause(c: dict, st: str) -> str:
    bs = c["bootstrap"]
    text = (
        f"{_arm(c['a'])} {_pct(c['a_recall'])} vs {_arm(c['b'])} {_pct(c['b_recall'])} "
        f"{c.get('metric_words', c['metric'])} on "
        f"{_where(c)} ({c['a_runs']} vs {c['b_runs']} runs, {c['n_queries']} queries): A - B = {_pts(bs['diff'])} "
        f"points [95% paired bootstrap {_pts(bs['low'])}, {_pts(bs['high'])}], Holm p {_eq(c['p_holm'])}, "
        f"McNemar rejects in {c['mcnemar_significant']} run pairs"
    )
    return f"{text} -> **{st}**"


def _drop_clause(d: dict, st: str) -> str:
    bs = d["bootstrap"]
    return (
        f"{_where(d)}: {_arm(d['a'])} {_pct(d['a_clean_recall'])} -> {_pct(d['a_fault_recall'])} "
        f"({_pts(d['a_change']['diff'])}), {_arm(d['b'])} {_pct(d['b_clean_recall'])} -> "
        f"{_pct(d['b_fault_recall'])} ({_pts(d['b_change']['diff'])}); A's change - B's = {_pts(bs['diff'])} points "
        f"[{_pts(bs['low'])}, {_pts(bs['high'])}], Holm p {_eq(d['p_holm'])} -> **{st}**"
    )


def _groups(results: Sequence[dict]) -> list[tuple[dict, list[dict]]]:
    """Results grouped by their claim (a comparison over several levels shares one claim), in order."""
    out: list[tuple[dict, list[dict]]] = []
    for r in results:
        c = r.get("claim")
        if not c:
            continue
        for claim, rs in out:
            if claim.get("entry") == c.get("entry") and claim["paper"] == c["paper"]:
                rs.append(r)
                break
        else:
            out.append((c, [r]))
    return out


def _expected(claim: dict, a: str, b: str, robustness: bool) -> str:
    if claim["expect"] == "none":
        return "no clear difference"
    better, worse = (a, b) if claim["expect"] == "a" else (b, a)
    return f"{better} loses less than {worse}" if robustness else f"{better} better than {worse}"


def conclusion_paragraph(comparisons: Sequence[dict], drops: Sequence[dict], runs_done: int, runs: int) -> str:
    """The study's conclusions (Markdown): the tally of its claims, then one item per claim with its numbers."""
    sentences, tally = [], {}
    for robustness, results in ((False, comparisons), (True, drops)):
        for claim, rs in _groups(results):
            a, b = _arm(rs[0]["a"]), _arm(rs[0]["b"])
            head = f"Paper: {claim['paper']} ({_expected(claim, a, b, robustness)})."
            done = [r for r in rs if not r.get("missing")]
            if not done:
                sentences.append(f"{head} Not answered yet: its runs are not finished.")
                tally["not run"] = tally.get("not run", 0) + 1
                continue
            sts = [status(claim["expect"], r["bootstrap"]["diff"], r["p_holm"]) for r in done]
            clause = _drop_clause if robustness else _comparison_clause
            body = "; ".join(clause(r, s) for r, s in zip(done, sts))
            counts = {s: sts.count(s) for s in dict.fromkeys(sts)}
            if len(done) == 1:
                overall = sts[0]
            elif len(counts) == 1:
                overall = f"{sts[0]} at every level"
            else:
                overall = "mixed: " + ", ".join(f"{s} at {k} of {len(done)}" for s, k in counts.items())
            missing = len(rs) - len(done)
            more = f" ({missing} of its comparisons not run yet)" if missing else ""
            sentences.append(f"{head} Here: {body}. Overall: **{overall}**{more}.")
            key = sts[0] if len(counts) == 1 else "mixed"
            tally[key] = tally.get(key, 0) + 1
    if not sentences:
        return "No claim of the paper is attached to this study's comparisons."
    n = sum(tally.values())
    summary = ", ".join(f"{k} {v}" for k, v in tally.items())
    head = (
        f"Of the {n} claims of the paper tested here: {summary} (5% level, Holm within each table; {runs_done}/{runs} "
        "runs done). 'Not confirmed' means the test cannot tell the two apart on these queries and seeds; the 95% "
        "interval bounds the difference that remains possible."
    )
    return "\n".join([head, "", *[f"- {t}" for t in sentences]])


def drops_markdown(drops: Sequence[dict]) -> str:
    """The robustness table: per fault, each arm's R@1 clean -> faulty and the difference in differences."""
    head = (
        "| fault | A | B | A clean -> faulty (change [95%]) | B clean -> faulty (change [95%]) "
        "| A's change - B's [95% paired bootstrap] | p | p Holm | McNemar clean vs faulty p <= 0.05 (A; B) "
        "| verdict (Holm, 5%) |"
    )
    lines = [head, "|" + "---|" * 10]
    for d in drops:
        if d.get("missing"):
            why = f"not comparable: {d['error']}" if d.get("error") else "not run yet"
            lines.append(f"| {_where(d)} | {_arm(d['a'])} | {_arm(d['b'])} | - | - | - | - | - | - | {why} |")
            continue
        cells = []
        for s in ("a", "b"):
            ch = d[f"{s}_change"]
            cells.append(
                f"{_pct(d[f'{s}_clean_recall'])} -> {_pct(d[f'{s}_fault_recall'])} "
                f"({_pts(ch['diff'])} [{_pts(ch['low'])}, {_pts(ch['high'])}])"
            )
        mc = "; ".join(
            f"{sum(m['p'] <= ALPHA for m in d[f'{s}_mcnemar'])}/{len(d[f'{s}_mcnemar'])}" for s in ("a", "b")
        )
        bs = d["bootstrap"]
        lines.append(
            f"| {_where(d)} | {_arm(d['a'])} | {_arm(d['b'])} | {cells[0]} | {cells[1]} | {_pts(bs['diff'])} "
            f"[{_pts(bs['low'])}, {_pts(bs['high'])}] | {fmt_p(bs['p'])} | {fmt_p(d['p_holm'])} | {mc} | **{d['verdict']}** |"
        )
    return "\n".join(lines)
