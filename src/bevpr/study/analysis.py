"""A study's numbers from its run folders: recall rows, paired tests, Holm, and the verdicts' wording.

Every recall is a count over the evaluated queries of one session (``test_queries.csv``), stacked over
the seeds (and, for pooled evaluations such as ``fault_d*``, over the fault draws: one row per
(seed, draw)). A comparison of A and B on the same queries gives:

- the exact McNemar test per pair of rows with the same (seed, evaluation) (a training-free side with
  one run is paired with every row of the other);
- the paired place-level bootstrap of the difference of the row-mean recalls, A - B
  (:func:`bevpr.evaluation.statistics.paired_bootstrap`: places resampled, the same for both sides;
  rows resampled per side);
- the bootstrap p-value Holm-adjusted over all comparisons of the study's table.

A robustness comparison (``drops``) asks whether A loses less than B from a clean to a faulty evaluation:
per seed and query the change (faulty - clean, the faulty rows of a seed averaged over its draws), and the
same paired bootstrap of A's mean change minus B's; Holm-adjusted over the study's robustness table.

The verdict is worded from the test alone: "A beats B" iff the Holm-adjusted p <= alpha and the
difference is > 0 ("B beats A" iff < 0); otherwise "no significant difference".
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevpr.evaluation.statistics import (
    block_bootstrap_interval,
    holm,
    mcnemar_exact,
    paired_bootstrap,
    place_blocks,
    wilson_interval,
)
from bevpr.reporting.run_files import BLOCK_M, MissingColumn, read_query_table
from bevpr.reporting.runs import QuerySetMismatch
from bevpr.study.runner import run_status
from bevpr.study.spec import R_AT_1, Drop, Metric, RunItem, Side, Study

ALPHA = 0.05


@dataclass
class SideHits:
    """(S, M) hits of one side, one row per (seed, evaluation), on the queries ``ids`` at ``xy``."""

    keys: list[tuple[int | None, str]]
    hits: np.ndarray
    ids: np.ndarray
    xy: np.ndarray
    runs: list[Path]


def run_index(items: list[RunItem]) -> dict[tuple[str, int | None, str], RunItem]:
    return {(it.arm, it.seed, it.evaluation): it for it in items}


def side_hits(
    study: Study,
    index: dict,
    arm: str,
    on: str,
    session: str,
    n: int = 1,
    ref_ids: np.ndarray | None = None,
    ref_xy: np.ndarray | None = None,
    yaw_max_deg: float | None = None,
) -> SideHits | None:
    """The side's hits aligned to ``ref_ids`` (default: its first run's query order); None when none of
    its runs is done. A hit is R@n, or with ``yaw_max_deg`` a top-1 correct query whose yaw error is under
    that many degrees. Raises :class:`QuerySetMismatch` when a run's evaluated queries differ."""
    keys, rows, runs = [], [], []
    ref, xy = ref_ids, ref_xy
    for ev in study.eval_names(on):
        for (a, seed, e), it in index.items():
            if a != arm or e != ev or run_status(it) != "done":
                continue
            table = read_query_table(it.run_dir / "test_queries.csv")
            qid, h = table.hits(session, n) if yaw_max_deg is None else table.yaw_hits(session, yaw_max_deg)
            qid = np.array([q.split("/", 1)[-1] for q in qid])  # frame ids: a base-derived session has the same frames
            s = table.sessions[session]
            ref = qid if ref is None else ref
            order = {q: i for i, q in enumerate(ref)}
            if len(qid) != len(ref) or set(qid.tolist()) != set(order):
                raise QuerySetMismatch(
                    f"{it.run_dir}: session '{session}' was evaluated on {len(qid)} queries, the other runs on "
                    f"{len(ref)} (not the same queries: the same world, sessions, region and radius are needed)"
                )
            idx = np.array([order[q] for q in qid], dtype=np.int64)
            row = np.zeros(len(ref), bool)
            row[idx] = h
            qxy = np.zeros((len(ref), 2))
            qxy[idx] = s["xy"][s["has_positive"]]
            if xy is None:
                xy = qxy
            elif np.abs(qxy - xy).max() > 1e-3:
                raise QuerySetMismatch(
                    f"{it.run_dir}: session '{session}': the same frame ids lie elsewhere than in the other runs "
                    "(not the same queries)"
                )
            keys.append((seed, ev))
            rows.append(row)
            runs.append(it.run_dir)
    if not rows:
        return None
    return SideHits(keys, np.stack(rows), np.asarray(ref), xy, runs)


def recall_metric(sh: SideHits, n_boot: int = 2000) -> dict:
    """Results-schema recall: row mean, std over rows, k (per-row mean), n, block (and one-row Wilson);
    per run (row) its k and Wilson interval (``wilson_per_run``)."""
    k_rows = sh.hits.sum(1)
    n = int(sh.hits.shape[1])
    multi = len(k_rows) > 1
    k = float(k_rows.mean())
    return {
        "value": k / n if n else float("nan"),
        "std": float((sh.hits.mean(1)).std(ddof=1)) if multi else None,
        "k": k if multi else int(k),
        "k_per_run": [int(v) for v in k_rows],
        "wilson_per_run": [list(wilson_interval(int(v), n)) for v in k_rows],
        "runs": [f"seed {s}, {e}" for s, e in sh.keys],
        "n": n,
        "n_seeds": len(k_rows),
        "wilson": None if multi else list(wilson_interval(int(k), n)),
        "block": list(block_bootstrap_interval(sh.hits, place_blocks(sh.xy, BLOCK_M), n_boot=n_boot)),
    }


def _pairs(a: SideHits, b: SideHits) -> list[tuple[int, int]]:
    if len(a.keys) == 1 and a.keys[0][0] is None:
        return [(0, j) for j in range(len(b.keys))]
    if len(b.keys) == 1 and b.keys[0][0] is None:
        return [(i, 0) for i in range(len(a.keys))]
    ib = {k: j for j, k in enumerate(b.keys)}
    exact = [(i, ib[k]) for i, k in enumerate(a.keys) if k in ib]
    if exact:
        return exact
    # the same model on two evaluations (e.g. clean vs faulty): pair the runs of each seed in order
    out = []
    for seed in dict.fromkeys(s for s, _ in a.keys):
        ia = [i for i, (s, _) in enumerate(a.keys) if s == seed]
        jb = [j for j, (s, _) in enumerate(b.keys) if s == seed]
        out += list(zip(ia, jb))
    return out


def compare_sides(
    study: Study, index: dict, a: Side, b: Side, met: Metric = R_AT_1, n_boot: int = 10000
) -> dict | None:
    """McNemar per paired row and the paired bootstrap of A - B of the metric ``met`` (default R@1); None when a
    side has no finished run."""
    ha = side_hits(study, index, a.arm, a.on, a.session, met.n, yaw_max_deg=met.yaw_max_deg)
    if ha is None:
        return None
    hb = side_hits(study, index, b.arm, b.on, b.session, met.n, ha.ids, ha.xy, yaw_max_deg=met.yaw_max_deg)
    if hb is None:
        return None
    pairs = []
    for i, j in _pairs(ha, hb):
        m = mcnemar_exact(ha.hits[i], hb.hits[j])
        pairs.append(
            {"a_run": f"seed {ha.keys[i][0]}, {ha.keys[i][1]}", "b_run": f"seed {hb.keys[j][0]}, {hb.keys[j][1]}", **m}
        )
    bs = paired_bootstrap(ha.hits, hb.hits, place_blocks(ha.xy, BLOCK_M), n_boot=n_boot)
    return {
        "a": a.text,
        "b": b.text,
        "metric": met.label,
        "metric_words": met.words,
        "n_queries": int(ha.hits.shape[1]),
        "a_recall": float(ha.hits.mean()),
        "b_recall": float(hb.hits.mean()),
        "a_runs": len(ha.keys),
        "b_runs": len(hb.keys),
        "mcnemar": pairs,
        "bootstrap": bs,
    }


def _per_seed(sh: SideHits) -> dict:
    """Seed -> (M,) mean hit rate over that seed's rows (its fault draws)."""
    out = {}
    for seed in dict.fromkeys(s for s, _ in sh.keys):
        out[seed] = sh.hits[[i for i, (s, _) in enumerate(sh.keys) if s == seed]].mean(0)
    return out


def compare_drop(study: Study, index: dict, d: Drop, n: int = 1, n_boot: int = 10000) -> dict | None:
    """Robustness of A vs B: per seed, the per-query R@n change from the clean evaluation to the faulty one
    (mean over the seed's fault draws), for each arm; the paired place-level bootstrap of the mean change,
    A's minus B's (> 0: A loses less), and of each arm's own change. Per arm and run, the exact McNemar test of
    the faulty run against the same seed's clean run. None while a side has no finished run."""
    fa = side_hits(study, index, d.a.arm, d.a.on, d.a.session, n)
    if fa is None:
        return None
    sides = [side_hits(study, index, s.arm, s.on, s.session, n, fa.ids, fa.xy) for s in (d.a_clean, d.b, d.b_clean)]
    if any(s is None for s in sides):
        return None
    ca, fb, cb = sides
    out = {"a": d.a.text, "b": d.b.text, "a_clean": d.a_clean.text, "b_clean": d.b_clean.text}
    out.update({"metric": f"R@{n}", "n_queries": int(fa.hits.shape[1])})
    blocks = place_blocks(fa.xy, BLOCK_M)
    changes = {}
    for name, f, c in (("a", fa, ca), ("b", fb, cb)):
        fs, cs = _per_seed(f), _per_seed(c)
        seeds = [s for s in fs if s in cs]
        if not seeds:
            return None
        changes[name] = np.stack([fs[s] - cs[s] for s in seeds])
        mc = []
        for i, (seed, ev) in enumerate(f.keys):
            j = next((j for j, (s, _) in enumerate(c.keys) if s == seed), None)
            if j is not None:
                mc.append({"run": f"seed {seed}, {ev}", **mcnemar_exact(c.hits[j], f.hits[i])})
        out[f"{name}_seeds"] = seeds
        out[f"{name}_clean_recall"] = float(np.mean([cs[s].mean() for s in seeds]))
        out[f"{name}_fault_recall"] = float(np.mean([fs[s].mean() for s in seeds]))
        out[f"{name}_change"] = paired_bootstrap(changes[name], np.zeros((1, len(blocks))), blocks, n_boot=n_boot)
        out[f"{name}_mcnemar"] = mc  # a_only: clean only (lost by the fault), b_only: faulty only
    out["bootstrap"] = paired_bootstrap(changes["a"], changes["b"], blocks, n_boot=n_boot)
    return out


def _worded(diff: float, p_holm: float, alpha: float, a_wins: str, b_wins: str, neither: str) -> str:
    """The wording of one Holm-adjusted paired test: who is ahead only where p_holm <= alpha."""
    if p_holm <= alpha and diff > 0:
        return a_wins
    if p_holm <= alpha and diff < 0:
        return b_wins
    return neither


def drop_verdict(a: str, b: str, diff: float, p_holm: float, alpha: float = ALPHA) -> str:
    """Wording of a robustness comparison (diff = A's change - B's change, from the Holm-adjusted test)."""
    return _worded(
        diff,
        p_holm,
        alpha,
        f"{a} loses less than {b}",
        f"{b} loses less than {a}",
        f"no significant difference in loss between {a} and {b}",
    )


def verdict(a: str, b: str, diff: float, p_holm: float, alpha: float = ALPHA) -> str:
    """The only wording a table uses for a comparison (from the Holm-adjusted paired test)."""
    return _worded(
        diff, p_holm, alpha, f"{a} beats {b}", f"{b} beats {a}", f"no significant difference between {a} and {b}"
    )


def _holm_table(entries, compute, word, alpha: float) -> list[dict]:
    """One table of paired tests: ``compute(entry)`` per entry (None or a query-set mismatch: reported as
    missing), the paper's claim attached, then the bootstrap p-values Holm-adjusted over the finished entries
    and each verdict worded by ``word(a, b, diff, p_holm, alpha)``."""
    out = []
    for e in entries:
        try:
            r = compute(e)
        except (QuerySetMismatch, MissingColumn) as err:  # reported in the table, not a dead report
            r = {"a": e.a.text, "b": e.b.text, "missing": True, "error": str(err)}
        r = r if r is not None else {"a": e.a.text, "b": e.b.text, "missing": True}
        r["claim"] = (
            None if e.claim is None else {"paper": e.claim.paper, "expect": e.claim.expect, "entry": e.claim.entry}
        )
        out.append(r)
    done = [r for r in out if not r.get("missing")]
    for r, p in zip(done, holm([r["bootstrap"]["p"] for r in done]) if done else []):
        r["p_holm"] = float(p)
        r["verdict"] = word(r["a"], r["b"], r["bootstrap"]["diff"], r["p_holm"], alpha)
    return out


def drops(study: Study, index: dict, n: int = 1, n_boot: int = 10000, alpha: float = ALPHA) -> list[dict]:
    """Every robustness comparison of the study, Holm-adjusted over the finished ones (their own table)."""
    return _holm_table(study.drops, lambda d: compare_drop(study, index, d, n, n_boot), drop_verdict, alpha)


def comparisons(study: Study, index: dict, n_boot: int = 10000, alpha: float = ALPHA) -> list[dict]:
    """Every comparison of the study, each on its own metric (``metric:``, default R@1), with its Holm-adjusted
    p (over the finished comparisons of the table) and verdict."""
    out = _holm_table(
        study.comparisons, lambda c: compare_sides(study, index, c.a, c.b, c.metric, n_boot), verdict, alpha
    )
    for r in out:
        if "p_holm" in r:
            sig = sum(m["p"] <= alpha for m in r["mcnemar"])
            r["mcnemar_significant"] = f"{sig}/{len(r['mcnemar'])}"
    return out


def read_columns(path: Path, session: str) -> dict[str, np.ndarray]:
    """Per-query columns of a session needed beyond :class:`QueryTable`: top-k planar distances (M, k)
    metres, nearest positive distance, yaw error (degrees, nan where absent), top-1 correct, has_positive."""
    with open(path, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["session"] == session]
    if not rows:
        raise KeyError(f"{path}: no queries of session '{session}'")
    dist = [[float(v) for v in r["top_k_dist_m"].split(";")] for r in rows]
    k = min(len(d) for d in dist)
    return {
        "top_k_dist_m": np.array([d[:k] for d in dist], dtype=np.float64),
        "nearest_positive_m": np.array([float(r["nearest_positive_m"]) for r in rows]),
        "yaw_err_deg": np.array([float(r["yaw_err_deg"]) if r["yaw_err_deg"] else np.nan for r in rows]),
        "top1_correct": np.array([r["top1_correct"] == "1" for r in rows]),
        "has_positive": np.array([r["has_positive"] == "1" for r in rows]),
    }


def recall_vs_radius(cols: dict, radii, n: int = 5) -> list[dict]:
    """R@n at each revisit radius r from one run's per-query table: a query is evaluated iff its nearest
    database frame is within r, and localized iff one of its top n retrieved frames is within r."""
    d = cols["top_k_dist_m"]
    if d.shape[1] < n:
        raise ValueError(f"recall_vs_radius: the table keeps the top {d.shape[1]} frames, R@{n} needs {n}")
    best = d[:, :n].min(1)
    out = []
    for r in radii:
        ev = cols["nearest_positive_m"] <= r
        k = int((best[ev] <= r).sum())
        out.append({"radius_m": float(r), "k": k, "n": int(ev.sum())})
    return out


def yaw_stats(cols: dict, threshold_deg: float = 5.0) -> dict:
    """Yaw error quartiles (degrees) over the queries whose top-1 is correct, and the share of the
    evaluated queries localized (top-1) with a yaw error under ``threshold_deg`` (k/n)."""
    ok = cols["has_positive"] & cols["top1_correct"] & np.isfinite(cols["yaw_err_deg"])
    e = cols["yaw_err_deg"][ok]
    q = np.percentile(e, [25, 50, 75]).tolist() if len(e) else [float("nan")] * 3
    return {
        "p25": q[0],
        "p50": q[1],
        "p75": q[2],
        "k_under": int((e < threshold_deg).sum()),
        "n": int(cols["has_positive"].sum()),
        "n_top1_correct": int(ok.sum()),
        "threshold_deg": threshold_deg,
    }
