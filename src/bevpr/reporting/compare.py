"""Compare two methods on the same queries, from their run folders' ``test_queries.csv``.

Per query session: the recall of each side (k/n; seed mean +- std with several seeds), the exact
McNemar test for each pair of runs with the same seed (or, without seeds, in folder order), the paired
place-level bootstrap of the seed-mean difference (places and seeds resampled), and Holm-adjusted
bootstrap p-values over the sessions compared. Refuses runs evaluated on different queries.
"""

from __future__ import annotations

import numpy as np

from bevpr.evaluation.statistics import holm, mcnemar_exact, paired_bootstrap, place_blocks
from bevpr.reporting.run_files import BLOCK_M
from bevpr.reporting.runs import Run, aligned_hits


def seed_pairs(a: list[Run], b: list[Run]) -> list[tuple[Run, Run]]:
    """Runs of A and B with the same seed; without seeds on both sides, pairs in folder order."""
    sa = {r.seed: r for r in a if r.seed is not None}
    sb = {r.seed: r for r in b if r.seed is not None}
    common = sorted(set(sa) & set(sb))
    if common:
        return [(sa[s], sb[s]) for s in common]
    return list(zip(a, b))


def compare_runs(
    a: list[Run], b: list[Run], sessions: list[str] | None = None, n: int = 1, n_boot: int = 10000, seed: int = 0
) -> dict:
    """``{session: {"a": {...}, "b": {...}, "mcnemar": [...], "bootstrap": {...}, "p_holm": float}}``."""
    if not a or not b:
        raise ValueError("compare: need at least one run on each side")
    ref = a[0]
    names = sessions or [s for s in ref.table.sessions if all(s in r.table.sessions for r in a + b)]
    if not names:
        raise ValueError(f"compare: no query session is common to all runs (first run has {list(ref.table.sessions)})")
    out = {}
    for s in names:
        ha, xy = aligned_hits(a, s, n, ref)
        hb, _ = aligned_hits(b, s, n, ref)
        blocks = place_blocks(xy, BLOCK_M)
        pairs = []
        for ra, rb in seed_pairs(a, b):
            pa, _ = aligned_hits([ra], s, n, ref)
            pb, _ = aligned_hits([rb], s, n, ref)
            pairs.append({"seed": ra.seed, **mcnemar_exact(pa[0], pb[0])})
        out[s] = {
            "a": _side(ha),
            "b": _side(hb),
            "mcnemar": pairs,
            "bootstrap": paired_bootstrap(ha, hb, blocks, n_boot=n_boot, seed=seed),
        }
    adj = holm([out[s]["bootstrap"]["p"] for s in names])
    for s, p in zip(names, adj):
        out[s]["p_holm"] = float(p)
    return out


def _side(h: np.ndarray) -> dict:
    r = h.mean(1)
    return {
        "runs": int(h.shape[0]),
        "n": int(h.shape[1]),
        "k": [int(v) for v in h.sum(1)],
        "mean": float(r.mean()),
        "std": float(r.std(ddof=1)) if len(r) > 1 else None,
    }


def _mcnemar_cell(m: dict) -> str:
    seed = "" if m["seed"] is None else f"seed {m['seed']}: "
    return f"{seed}{m['a_only']}/{m['b_only']}, p={m['p']:.3g}"


def markdown(result: dict, label_a: str = "A", label_b: str = "B", n: int = 1) -> str:
    """One row per session: both recalls, the bootstrap difference with its interval, McNemar per seed."""

    def side(x):
        ks = "/".join(str(k) for k in x["k"])
        sd = "" if x["std"] is None else f" +- {100 * x['std']:.1f}"
        return f"{100 * x['mean']:.1f}{sd} ({ks} of {x['n']})"

    head = f"| session | {label_a} R@{n} | {label_b} R@{n} | A - B [95% paired bootstrap] | p (bootstrap) | p Holm | McNemar per seed (A only / B only, exact p) |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for s, r in result.items():
        bs = r["bootstrap"]
        mc = "; ".join(_mcnemar_cell(m) for m in r["mcnemar"])
        lines.append(
            f"| {s} | {side(r['a'])} | {side(r['b'])} | {100 * bs['diff']:+.1f} [{100 * bs['low']:+.1f}, "
            f"{100 * bs['high']:+.1f}] | {bs['p']:.3g} | {r['p_holm']:.3g} | {mc} |"
        )
    lines.append("")
    lines.append(
        f"Same evaluated queries on both sides (checked). Bootstrap: {BLOCK_M:g} m place blocks, paired, seeds "
        "resampled per side; Holm over the sessions listed."
    )
    return "\n".join(lines)
