"""Scan Context: binning, shift search (rotation by k sectors -> distance ~0 at shift k), retrieval."""

import numpy as np
import pytest

from bevpr.baselines.scan_context import ScanContextParams, rank, ring_key, sc_distance, scan_context
from bevpr.evaluation.retrieval import evaluate_retrieval

P = ScanContextParams(num_rings=8, num_sectors=24, max_range=40.0)


def _scene(rng, n=300):
    """Random sparse structure (300 points in 192 bins): up to 40 m, heights 0..6 m (body frame)."""
    r = rng.uniform(1.0, 39.0, n)
    a = rng.uniform(0, 2 * np.pi, n)
    return np.stack([r * np.cos(a), r * np.sin(a), rng.uniform(0, 6, n), np.zeros(n)], 1)


def _rotate(points, yaw):
    c, s = np.cos(yaw), np.sin(yaw)
    out = points.copy()
    out[:, 0], out[:, 1] = c * points[:, 0] - s * points[:, 1], s * points[:, 0] + c * points[:, 1]
    return out


def test_scan_context_bins_max_height_per_ring_and_sector():
    pts = np.array([[10.0, 0.1, 2.0, 0], [10.5, 0.2, 3.0, 0], [0.1, 10.0, 1.0, 0], [50.0, 0, 9.0, 0]])
    sc = scan_context(pts, P)  # 5 m rings, 15 deg sectors
    assert sc.shape == (8, 24)
    assert sc[2, 0] == 3.0  # two points in ring 2 sector 0: the max height
    assert sc[2, 5] == 1.0  # (0.1, 10) m: 10.0005 m -> ring 2, azimuth 89.4 deg (CCW from +x) -> sector 5
    assert np.count_nonzero(sc) == 2  # the point at 50 m is beyond max_range


@pytest.mark.parametrize("k", [0, 1, 7, 23])
def test_rotation_by_k_sectors_gives_zero_distance_at_shift_k(k):
    rng = np.random.default_rng(k)
    pts = _scene(rng)
    sc = scan_context(pts, P)
    rot = scan_context(_rotate(pts, k * 2 * np.pi / P.num_sectors), P)
    np.testing.assert_allclose(ring_key(rot), ring_key(sc))  # ring key: rotation invariant
    d, shift = sc_distance(rot[None], sc[None, None])
    assert d[0, 0] < 1e-6 and shift[0, 0] == k
    other = scan_context(_scene(np.random.default_rng(100 + k)), P)
    d2, _ = sc_distance(rot[None], other[None, None])
    assert d2[0, 0] > 0.05  # another place is far


def test_sc_distance_matches_a_loop_over_shifts():
    rng = np.random.default_rng(3)
    q = np.maximum(rng.normal(size=(2, 8, 24)), 0)
    c = np.maximum(rng.normal(size=(2, 3, 8, 24)), 0)
    q[0, :, 5] = 0  # empty columns are left out of the mean
    d, shift = sc_distance(q, c)
    for i in range(2):
        for j in range(3):
            best = []
            for n in range(24):
                cr = np.roll(c[i, j], n, axis=-1)
                nq, nc = np.linalg.norm(q[i], axis=0), np.linalg.norm(cr, axis=0)
                ok = (nq > 0) & (nc > 0)
                best.append(1 - np.mean((q[i][:, ok] * cr[:, ok]).sum(0) / (nq[ok] * nc[ok])))
            assert d[i, j] == pytest.approx(min(best), abs=1e-9)
            assert shift[i, j] == int(np.argmin(best))


def test_retrieval_on_a_hand_built_route():
    """Six places on a line 10 m apart, each its own scene; queries are the places rotated (random yaw in whole
    sectors) with 5% of the points dropped: Scan Context finds every one at rank 1, R@1 = 6/6."""
    rng = np.random.default_rng(0)
    scenes = [_scene(rng) for _ in range(6)]
    db = np.stack([scan_context(s, P) for s in scenes])
    qs = []
    for s in scenes:
        keep = rng.random(len(s)) > 0.05
        qs.append(scan_context(_rotate(s[keep], rng.integers(24) * 2 * np.pi / 24), P))
    q = np.stack(qs)
    nn, dist, _ = rank(db, q, depth=5, num_candidates=3)
    assert (nn[:, 0] == np.arange(6)).all()
    assert (np.diff(dist, axis=1) >= 0).all()  # distances increase with rank
    xy = np.stack([np.arange(6) * 10.0, np.zeros(6)], 1)
    res = evaluate_retrieval(
        np.zeros((6, 1)), np.zeros((6, 1)), xy, xy, n_values=(1, 5), radii=(2.0,), top_k=5, ranking=(nn, dist)
    )
    assert res.counts["R@1"] == (6, 6)
    with pytest.raises(ValueError, match=r"ranking must be two \(6, 5\) arrays"):
        evaluate_retrieval(
            np.zeros((6, 1)), np.zeros((6, 1)), xy, xy, n_values=(1, 5), top_k=5, ranking=(nn[:, :3], dist[:, :3])
        )
