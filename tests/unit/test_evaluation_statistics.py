"""Wilson / McNemar / Holm against hand-computed and scipy values; bootstrap coverage and determinism."""

import numpy as np
import pytest
from scipy import stats

from bevpr.evaluation.statistics import (
    block_bootstrap_interval,
    holm,
    mcnemar_exact,
    paired_bootstrap,
    place_blocks,
    recall_interval_row,
    wilson_interval,
)


def test_wilson_hand_computed_and_scipy():
    # 87/102 (issue 9): [77.1, 90.9] percent
    lo, hi = wilson_interval(87, 102)
    assert (round(100 * lo, 1), round(100 * hi, 1)) == (77.1, 90.9)
    # k = 0: lower bound 0, upper z^2 / (n + z^2)
    z2 = stats.norm.ppf(0.975) ** 2
    assert wilson_interval(0, 10) == pytest.approx((0.0, z2 / (10 + z2)))
    for k, n in [(1, 7), (50, 60), (600, 600), (3, 1000)]:
        ref = stats.binomtest(k, n).proportion_ci(0.95, method="wilson")
        assert wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert np.isnan(wilson_interval(0, 0)[0])
    with pytest.raises(ValueError, match="k=5, n=4"):
        wilson_interval(5, 4)


def test_mcnemar_exact_hand_computed():
    # 4 discordant queries all won by B: p = 2 * 0.5^4 = 0.125 (issue 9's deformable vs vanilla)
    a = np.array([1, 1, 1, 0, 0, 0, 0, 1], bool)
    b = np.array([1, 1, 1, 1, 1, 1, 1, 1], bool)
    r = mcnemar_exact(a, b)
    assert (r["a_only"], r["b_only"], r["n"]) == (0, 4, 8) and r["p"] == pytest.approx(0.125)
    # b=1, c=5: p = 2 * (1 + 6) / 64
    a = np.array([1, 0, 0, 0, 0, 0, 1], bool)
    b = np.array([0, 1, 1, 1, 1, 1, 1], bool)
    assert mcnemar_exact(a, b)["p"] == pytest.approx(2 * 7 / 64)
    assert mcnemar_exact(a, b)["p"] == pytest.approx(stats.binomtest(1, 6, 0.5).pvalue)
    assert mcnemar_exact(a, a)["p"] == 1.0
    with pytest.raises(ValueError, match="query results"):
        mcnemar_exact(a, b[:-1])


def test_holm_hand_computed():
    # sorted 0.01, 0.02, 0.04 -> 3*0.01, max(0.03, 2*0.02), max(0.04, 0.04)
    assert holm([0.04, 0.01, 0.02]).tolist() == pytest.approx([0.04, 0.03, 0.04])
    assert holm([0.5, 0.6]).tolist() == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="p-values must lie"):
        holm([0.1, 1.5])


def test_place_blocks_group_cells():
    xy = np.array([[0.5, 0.5], [9.5, 1.0], [10.5, 0.0], [0.0, -0.5]])
    b = place_blocks(xy, 10.0)
    assert b[0] == b[1] and len({b[0], b[2], b[3]}) == 3


def test_block_bootstrap_deterministic_and_wider_than_wilson_for_correlated_queries():
    rng = np.random.default_rng(0)
    # 60 places, 10 queries each, all 10 share the outcome (perfectly correlated neighbours)
    place_ok = rng.random(60) < 0.7
    hits = np.repeat(place_ok, 10)
    blocks = np.repeat(np.arange(60), 10)
    a = block_bootstrap_interval(hits, blocks, seed=3)
    assert a == block_bootstrap_interval(hits, blocks, seed=3)
    w = wilson_interval(int(hits.sum()), hits.size)
    assert (a[1] - a[0]) > 2 * (w[1] - w[0])  # sqrt(10)-fold wider in theory
    # independent queries (one per block): close to the Wilson width
    ind = block_bootstrap_interval(hits, np.arange(hits.size), seed=0)
    assert abs((ind[1] - ind[0]) - (w[1] - w[0])) < 0.25 * (w[1] - w[0])


def test_block_bootstrap_coverage():
    # 200 simulated benchmarks with true recall 0.6 and blocks of 5 correlated queries: ~95% coverage
    rng = np.random.default_rng(1)
    blocks = np.repeat(np.arange(40), 5)
    truth = np.clip(0.6 + 0.3 * np.random.default_rng(2).standard_normal(200000), 0, 1).mean()
    covered = 0
    for t in range(200):
        p_block = np.clip(0.6 + 0.3 * rng.standard_normal(40), 0, 1)
        hits = rng.random((40, 5)) < p_block[:, None]
        lo, hi = block_bootstrap_interval(hits.ravel(), blocks, n_boot=500, seed=t)
        covered += lo <= truth <= hi
    assert 0.88 <= covered / 200 <= 0.99


def test_paired_bootstrap_detects_difference_and_refuses_different_queries():
    rng = np.random.default_rng(0)
    blocks = np.repeat(np.arange(100), 4)
    base = rng.random(400) < 0.6
    better = base | (rng.random(400) < 0.3)  # B-only wins never: A >= B on every query
    r = paired_bootstrap(np.stack([better, better]), np.stack([base, base, base]), blocks, n_boot=2000)
    assert r["diff"] == pytest.approx(better.mean() - base.mean())
    assert r["low"] > 0 and r["p"] < 0.01
    same = paired_bootstrap(base[None], base[None], blocks, n_boot=500)
    assert same["diff"] == 0 and same["p"] == 1.0
    assert paired_bootstrap(base[None], better[None], blocks, seed=5) == paired_bootstrap(
        base[None], better[None], blocks, seed=5
    )
    with pytest.raises(ValueError, match="not the same queries"):
        paired_bootstrap(base[None], base[None, :-1], blocks)


def test_recall_interval_row():
    hits = np.array([1, 1, 0, 1], bool)
    row = recall_interval_row(hits, np.arange(4))
    assert (row["k"], row["n"], row["value"]) == (3, 4, 0.75)
    assert row["wilson"] == pytest.approx(list(wilson_interval(3, 4)))
    assert row["block"][0] <= 0.75 <= row["block"][1]
    multi = recall_interval_row(np.stack([hits, ~hits]), np.arange(4))
    assert multi["wilson"] is None and multi["k"] == 2.0 and multi["value"] == 0.5
