"""Bad LiDAR input: NaN/inf rows, empty scans, over-cap scans (seeded random subsample, never truncation)."""

import numpy as np
import pytest

from bevpr.models.lidar.points import frame_seed, pad_points, prepare_points, sanitize_points, subsample_points


def _scan(n, seed=0):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 4)).astype(np.float32)


def test_sanitize_drops_nan_and_inf_rows_only():
    pts = _scan(10)
    pts[2, 0] = np.nan
    pts[5, 3] = np.inf
    pts[7, 1] = -np.inf
    out = sanitize_points(pts)
    assert out.shape == (7, 4) and out.dtype == np.float32
    assert np.isfinite(out).all()
    np.testing.assert_array_equal(out, pts[[0, 1, 3, 4, 6, 8, 9]])


def test_sanitize_and_pad_empty_scan():
    out = sanitize_points(np.zeros((0, 4), np.float32))
    assert out.shape == (0, 4)
    padded, valid = pad_points(out, 8)
    assert padded.shape == (8, 4) and not valid.any() and (padded == 0).all()
    # a scan that is all NaN becomes empty too
    padded, valid = prepare_points(np.full((5, 4), np.nan, np.float32), 8, rng=0)
    assert not valid.any() and np.isfinite(padded).all()


def test_bad_shape_is_a_clear_error():
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        sanitize_points(np.zeros((5, 3), np.float32))
    with pytest.raises(ValueError, match="max_points"):
        subsample_points(_scan(5), 0)


def test_subsample_is_seeded_random_not_truncation():
    pts = _scan(1000)
    pts[:, 0] = np.arange(1000)  # tag rows by index
    a = subsample_points(pts, 100, rng=3)
    b = subsample_points(pts, 100, rng=3)
    c = subsample_points(pts, 100, rng=4)
    assert a.shape == (100, 4)
    np.testing.assert_array_equal(a, b)  # same seed, same subset
    assert not np.array_equal(a, c)  # another seed, another subset
    idx = a[:, 0].astype(int)
    assert len(np.unique(idx)) == 100  # no replacement
    assert (np.diff(idx) > 0).all()  # original order kept
    assert not np.array_equal(idx, np.arange(100))  # not the first 100 points
    assert idx.max() > 500  # the tail of the scan is represented
    # under the cap: unchanged
    assert subsample_points(pts[:50], 100, rng=0) is not None
    np.testing.assert_array_equal(subsample_points(pts[:50], 100, rng=0), pts[:50])


def test_subsample_is_roughly_uniform():
    pts = _scan(4000)
    pts[:, 0] = np.arange(4000)
    idx = subsample_points(pts, 1000, rng=frame_seed(0, 17))[:, 0]
    hist = np.histogram(idx, bins=4, range=(0, 4000))[0]
    assert (np.abs(hist - 250) < 60).all()


def test_pad_refuses_to_truncate():
    with pytest.raises(ValueError, match="subsample_points first"):
        pad_points(_scan(20), 10)


def test_prepare_points_pipeline():
    pts = _scan(300)
    pts[::7, 2] = np.nan
    out, valid = prepare_points(pts, 128, rng=frame_seed(1, 2))
    assert out.shape == (128, 4) and valid.all() and np.isfinite(out).all()
    out2, valid2 = prepare_points(pts[:20], 128, rng=0)
    assert valid2.sum() == len(sanitize_points(pts[:20]))


def test_frame_seed_differs_per_frame_and_is_reproducible():
    a = frame_seed(0, 1).integers(0, 2**31, 4)
    b = frame_seed(0, 1).integers(0, 2**31, 4)
    c = frame_seed(0, 2).integers(0, 2**31, 4)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
