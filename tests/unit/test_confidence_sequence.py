"""Confidence calibration (logistic model, precision-recall) and the HMM sequence filter, on results with
known answers."""

from __future__ import annotations

import numpy as np
import pytest

from bevpr.evaluation.localization import precision_recall, share_at_precision, success
from bevpr.inference.confidence import POSE_FEATURES, ConfidenceModel, features
from bevpr.inference.errors import LocalizeError
from bevpr.inference.localizer import LocalizationResult
from bevpr.inference.sequence import SequenceConfig, apply_choice, filter_sequence


def result(xy, peaks, dists=None, rank=0):
    xy = np.asarray(xy, np.float64)
    k = len(xy)
    cand = {
        "x": xy[:, 0],
        "y": xy[:, 1],
        "yaw": np.zeros(k),
        "relative_yaw": np.zeros(k),
        "peak": np.asarray(peaks, np.float64),
        "sharpness": 10 * np.asarray(peaks, np.float64),
        "yaw_ratio": np.ones(k),
    }
    d = np.linspace(0.5, 0.9, k) if dists is None else np.asarray(dists, np.float64)
    return LocalizationResult(
        np.arange(k), np.arange(k), d, tuple(xy[rank]), 0.0, 0.0, 0.0, map_rank=rank, candidates=cand
    )


def test_features_by_hand():
    r = result([[0, 0], [1, 0], [10, 0]], [0.8, 0.4, 0.2], [0.3, 0.5, 0.6])
    f = dict(zip(POSE_FEATURES, features([r])[0]))
    assert f["peak"] == 0.8 and f["peak_ratio"] == pytest.approx(np.log(2.0))
    assert f["agreement"] == 0.5  # one of the two others within 2 m
    assert f["margin"] == pytest.approx(0.3)  # best other *place* (10 m away): 0.6 - 0.3
    assert f["distance"] == 0.3 and f["yaw_ratio"] == 0.0


def test_confidence_is_calibrated_and_monotonic(tmp_path):
    rng = np.random.default_rng(0)
    peaks = rng.uniform(0.1, 0.9, 400)
    ok = rng.uniform(size=400) < peaks  # P(success | peak) = peak
    rs = [result([[0, 0], [5, 0]], [p, 0.1]) for p in peaks]
    m = ConfidenceModel.fit(rs, ok)
    p = m.predict(rs)
    assert abs(p.mean() - ok.mean()) < 0.01  # maximum likelihood with an intercept: mean prediction = base rate
    order = np.argsort(peaks)
    assert np.corrcoef(peaks, p)[0, 1] > 0.9 and p[order[-20:]].mean() > p[order[:20]].mean() + 0.4
    path = m.save(tmp_path / "confidence.json")
    np.testing.assert_allclose(ConfidenceModel.load(path).predict(rs), p)
    (tmp_path / "bad.json").write_text('{"names": ["peak"], "mean": [0, 1]}')
    with pytest.raises(LocalizeError, match=r"bad\.json: cannot be read"):
        ConfidenceModel.load(tmp_path / "bad.json")
    with pytest.raises(LocalizeError, match="both successes and failures"):
        ConfidenceModel.fit(rs, np.ones(400, bool))


def test_precision_recall_and_share_at_precision_by_hand():
    conf = np.array([0.9, 0.8, 0.7, 0.6, 0.5, 0.4, 0.3, 0.2, 0.1, 0.05])
    ok = np.array([1, 1, 1, 1, 0, 1, 1, 0, 0, 0], bool)
    pr = precision_recall(conf, ok)
    np.testing.assert_allclose(pr["precision"][:5], [1, 1, 1, 1, 0.8])
    np.testing.assert_allclose(pr["recall"][:5], [0.1, 0.2, 0.3, 0.4, 0.4])
    s = share_at_precision(conf, ok, (0.8, 0.95, 1.0))
    assert s["0.8"]["share"] == pytest.approx(0.6) and s["0.8"]["accepted"] == 7  # 6/7 = 0.857
    assert s["0.95"]["share"] == pytest.approx(0.4) and s["1"]["correct"] == 4
    assert list(success(np.array([1.0, 1.0, 3.0]), np.array([4.0, np.nan, 1.0]))) == [True, True, False]


def test_hmm_keeps_the_consistent_track_and_restarts_after_a_gap():
    """A straight drive at 1 m per frame; candidate 1 (far away) outscores the true one at frames 3 and 7."""
    rs = []
    for t in range(10):
        peaks = [0.6, 0.3, 0.2]
        if t in (3, 7):
            peaks = [0.5, 0.7, 0.2]
        rs.append(result([[t, 0.0], [t + 40.0, 25.0], [-30.0, t]], peaks, rank=int(np.argmax(peaks))))
    ts = np.arange(10) * 1_000_000  # 1 s apart
    cfg = SequenceConfig(window=4, motion_sigma_m=3.0, peak_weight=10.0)
    choice = filter_sequence(rs, ts, cfg)
    assert list(choice) == [0] * 10
    ts_gap = ts.copy()
    ts_gap[7:] += 10_000_000  # frame 7 starts a new run: nothing before it to outvote its own best peak
    assert list(filter_sequence(rs, ts_gap, cfg)) == [0] * 7 + [1, 0, 0]
    apply_choice(rs, choice, np.zeros(3))
    assert rs[3].map_rank == 0 and rs[3].position == (3.0, 0.0)
    single = SequenceConfig(window=1)  # no memory: each frame's own best peak
    assert list(filter_sequence(rs, ts, single)) == [0, 0, 0, 1, 0, 0, 0, 1, 0, 0]


def test_apply_choice_with_fusion_keeps_the_fused_heading():
    """Fusion averages position and heading (circular mean) of the candidates near the chosen one, as the
    Localizer does; a later candidate far away does not count."""
    r = result([[0.0, 0.0], [1.0, 0.0], [30.0, 0.0]], [0.5, 0.5, 0.9])
    r.candidates["yaw"] = np.array([0.1, 0.3, 2.0])
    apply_choice([r], np.array([0]), np.zeros(3), fuse=(1.5, 50.0))
    assert r.position == pytest.approx((0.5, 0.0)) and r.heading == pytest.approx(0.2)
    apply_choice([r], np.array([0]), np.zeros(3))  # no fusion: the chosen candidate's own pose
    assert r.position == (0.0, 0.0) and r.heading == pytest.approx(0.1)


def test_calibration_where_every_query_succeeds_learns_from_the_alternatives():
    """Every calibration query is right (chosen candidate at the truth, high peak); the best other place
    (10 m away, lower peak) is what a wrong re-ranking would answer: added as failures, it is ranked
    below the right answers, and a result without another place gives no alternative."""
    from bevpr.inference.confidence import alternative_results, calibrate

    rng = np.random.default_rng(1)
    rs = [result([[0, 0], [1, 0], [10, 0]], [p, p - 0.05, p - 0.3]) for p in rng.uniform(0.5, 0.9, 60)]
    alts, src = alternative_results(rs + [result([[0, 0], [1, 0]], [0.5, 0.4])])
    assert len(alts) == 60 and list(src) == list(range(60)) and alts[0].position == (10.0, 0.0)
    assert rs[0].map_rank == 0 and rs[0].position == (0.0, 0.0)  # the originals are untouched
    m = calibrate(rs, np.zeros((60, 2)), np.zeros(60))
    assert m.meta["alternatives_added"] == 60 and m.meta["calibration_queries"] == 120
    assert m.predict(rs).min() > m.predict(alts).max()
