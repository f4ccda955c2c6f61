"""Intervals and paired tests for recall (a count k of n evaluated queries).

- :func:`wilson_interval`: 95% Wilson score interval of k/n (queries treated as independent).
- :func:`place_blocks` + :func:`block_bootstrap_interval`: queries about 1 m apart share their
  positives, so they are not independent; the place-level bootstrap resamples whole blocks of queries
  (cells of ``block_m`` metres of the map) and gives the wider, honest interval.
- :func:`mcnemar_exact`: two methods on the same queries (one seed each): exact two-sided McNemar
  test on the discordant queries.
- :func:`paired_bootstrap`: two methods on the same queries over several seeds each: the difference
  of seed-mean recalls, resampling places (paired: the same blocks for both) and seeds.
- :func:`holm`: Holm step-down adjusted p-values for a family of comparisons.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy import stats


def wilson_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n; (nan, nan) when n == 0."""
    k, n = int(k), int(n)
    if n == 0:
        return float("nan"), float("nan")
    if not 0 <= k <= n:
        raise ValueError(f"wilson_interval: need 0 <= k <= n, got k={k}, n={n}")
    z = float(stats.norm.ppf(0.5 + confidence / 2))
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def place_blocks(xy: np.ndarray, block_m: float = 10.0) -> np.ndarray:
    """(M,) int block label of each query: the ``block_m`` x ``block_m`` metre map cell it lies in.

    Queries of one place (neighbours along the route, and the same place driven the other way) fall
    in one cell; a cell is several revisit radii wide, so cells share few positives.
    """
    if block_m <= 0:
        raise ValueError(f"place_blocks: block_m must be > 0, got {block_m}")
    cells = np.floor(np.asarray(xy, dtype=np.float64)[:, :2] / float(block_m)).astype(np.int64)
    _, labels = np.unique(cells, axis=0, return_inverse=True)
    return labels.reshape(-1)


def _block_sums(hits: np.ndarray, blocks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-block hit sums (S, B) of a (S, M) hit matrix and block sizes (B,)."""
    _, inv = np.unique(blocks, return_inverse=True)
    inv = inv.reshape(-1)
    nb = int(inv.max()) + 1
    sums = np.zeros((hits.shape[0], nb))
    np.add.at(sums.T, inv, hits.T.astype(np.float64))
    return sums, np.bincount(inv, minlength=nb).astype(np.float64)


def _resample_counts(rng: np.random.Generator, n_boot: int, n: int) -> np.ndarray:
    """(n_boot, n) multiplicities of n items drawn with replacement, n_boot times."""
    return rng.multinomial(n, np.full(n, 1.0 / n), size=n_boot).astype(np.float64)


def _boot_means(hits: np.ndarray, blocks: np.ndarray, counts: np.ndarray, seed_w: np.ndarray) -> np.ndarray:
    sums, sizes = _block_sums(hits, blocks)
    # recall of the seed-mean on each resample: sum over drawn blocks of seed-averaged hits / queries drawn
    return ((seed_w @ sums) * counts).sum(1) / (counts @ sizes)


def block_bootstrap_interval(
    hits: np.ndarray,
    blocks: np.ndarray,
    confidence: float = 0.95,
    n_boot: int = 2000,
    seed: int = 0,
) -> tuple[float, float]:
    """Percentile interval of the recall by resampling blocks of queries (and seeds, with several).

    Args:
        hits: (M,) or (S, M) bool, query localized (one row per seed), evaluated queries only.
        blocks: (M,) block label of each query (:func:`place_blocks`).
        seed: random seed of the resampling (the interval is deterministic given it).
    """
    h = np.atleast_2d(np.asarray(hits, dtype=bool))
    blocks = np.asarray(blocks).reshape(-1)
    if h.shape[1] != len(blocks):
        raise ValueError(f"block_bootstrap_interval: {h.shape[1]} hits but {len(blocks)} block labels")
    if h.shape[1] == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    nb = len(np.unique(blocks))
    counts = _resample_counts(rng, n_boot, nb)
    seed_w = _resample_counts(rng, n_boot, h.shape[0]) / h.shape[0]
    means = _boot_means(h, blocks, counts, seed_w)
    a = (1 - confidence) / 2
    lo, hi = np.quantile(means, [a, 1 - a])
    return float(lo), float(hi)


def mcnemar_exact(a_correct: np.ndarray, b_correct: np.ndarray) -> dict:
    """Exact two-sided McNemar test of two methods on the same queries.

    Returns ``{"a_only": b, "b_only": c, "n": queries, "p": p}`` where b (c) counts queries only A (only
    B) localizes; p = min(1, 2 * P[Binomial(b + c, 1/2) <= min(b, c)]), 1.0 when b + c == 0.
    """
    a = np.asarray(a_correct, dtype=bool)
    b = np.asarray(b_correct, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"mcnemar_exact: the two methods have {a.shape} and {b.shape} query results")
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    m = only_a + only_b
    p = 1.0 if m == 0 else min(1.0, 2.0 * float(stats.binom.cdf(min(only_a, only_b), m, 0.5)))
    return {"a_only": only_a, "b_only": only_b, "n": int(a.size), "p": p}


def paired_bootstrap(
    a_hits: np.ndarray,
    b_hits: np.ndarray,
    blocks: np.ndarray,
    confidence: float = 0.95,
    n_boot: int = 10000,
    seed: int = 0,
) -> dict:
    """Difference of seed-mean recalls A - B on the same queries, paired place-level bootstrap.

    Each resample draws blocks of queries with replacement (the same blocks for A and B) and, for each
    method independently, its seeds with replacement. Args: a_hits (Sa, M), b_hits (Sb, M) bool;
    blocks (M,). Returns ``{"diff", "low", "high", "p"}``: observed difference, percentile interval and
    the two-sided bootstrap p-value (twice the share of resampled differences on the far side of 0).
    Real-valued rows work the same way (e.g. per-query recall changes in [-1, 1]: a difference in differences).
    """
    a = np.atleast_2d(np.asarray(a_hits, dtype=np.float64))
    b = np.atleast_2d(np.asarray(b_hits, dtype=np.float64))
    blocks = np.asarray(blocks).reshape(-1)
    if a.shape[1] != b.shape[1] or a.shape[1] != len(blocks):
        raise ValueError(
            f"paired_bootstrap: A has {a.shape[1]} queries, B {b.shape[1]}, blocks {len(blocks)}: not the same queries"
        )
    rng = np.random.default_rng(seed)
    nb = len(np.unique(blocks))
    counts = _resample_counts(rng, n_boot, nb)
    wa = _resample_counts(rng, n_boot, a.shape[0]) / a.shape[0]
    wb = _resample_counts(rng, n_boot, b.shape[0]) / b.shape[0]
    d = _boot_means(a, blocks, counts, wa) - _boot_means(b, blocks, counts, wb)
    diff = float(a.mean() - b.mean())
    al = (1 - confidence) / 2
    lo, hi = np.quantile(d, [al, 1 - al])
    p = min(1.0, 2.0 * min(float((d <= 0).mean()), float((d >= 0).mean())))
    return {"diff": diff, "low": float(lo), "high": float(hi), "p": p}


def holm(pvalues: Sequence[float]) -> np.ndarray:
    """Holm step-down adjusted p-values (same order as given): reject H_i at level alpha iff adj_i <= alpha."""
    p = np.asarray(pvalues, dtype=np.float64)
    if p.ndim != 1:
        raise ValueError("holm: expected a 1-D sequence of p-values")
    if np.any((p < 0) | (p > 1) | ~np.isfinite(p)):
        raise ValueError(f"holm: p-values must lie in [0, 1], got {p.tolist()}")
    m = len(p)
    order = np.argsort(p, kind="stable")
    adj = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * p[order]))
    out = np.empty(m)
    out[order] = adj
    return out


def recall_interval_row(
    hits: np.ndarray, blocks: np.ndarray, confidence: float = 0.95, n_boot: int = 2000, seed: int = 0
) -> dict:
    """One recall with its statistics: ``{"value", "k", "n", "wilson": [lo, hi], "block": [lo, hi]}``
    for a (M,) bool vector over the evaluated queries (or (S, M) over seeds: k is then the seed mean)."""
    h = np.atleast_2d(np.asarray(hits, dtype=bool))
    n = int(h.shape[1])
    k = float(h.sum(1).mean())
    row = {"value": k / n if n else float("nan"), "k": k if h.shape[0] > 1 else int(k), "n": n}
    row["wilson"] = list(wilson_interval(int(round(k)), n, confidence)) if h.shape[0] == 1 else None
    row["block"] = list(block_bootstrap_interval(h, blocks, confidence, n_boot, seed))
    return row
