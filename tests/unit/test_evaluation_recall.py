"""Recall@N on hand-computed cases, FAISS index, yaw error summary."""

import numpy as np
import pytest

from bevpr.evaluation.index import FlatL2Index
from bevpr.evaluation.recall import RecallResult, one_percent_n, recall_at_n, recall_from_retrieval
from bevpr.evaluation.yaw_error import wrap_deg, yaw_error_summary, yaw_errors_deg


def _case():
    # database: 4 places on a line, descriptors one-hot-ish
    db_xy = np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]])
    db_desc = np.eye(4, dtype=np.float32)
    # q0 at place 0, descriptor nearest place 0 -> correct at 1
    # q1 at place 1, descriptor nearest place 3, then place 1 -> correct at 2
    # q2 at place 2, descriptor nearest 0, then 1, then 3, then 2 -> correct at 4
    # q3 at (100, 0): no database place within 2 m -> excluded
    q_xy = np.array([[0.5, 0], [10, 1], [21, 0], [100, 0]])
    q_desc = np.array([[1, 0, 0, 0], [0, 0.5, 0, 0.9], [0.9, 0.6, 0.1, 0.3], [0, 0, 0, 1]], dtype=np.float32)
    return q_desc, db_desc, q_xy, db_xy


def test_recall_hand_computed():
    r = recall_at_n(*_case(), n_values=(1, 2, 3, 4), radius=2.0)
    assert isinstance(r, RecallResult) and isinstance(r, dict)
    assert r == pytest.approx({1: 1 / 3, 2: 2 / 3, 3: 2 / 3, 4: 1.0})
    assert (r.evaluated, r.excluded) == (3, 1)


def test_recall_refilters_per_radius():
    q_desc, db_desc, q_xy, db_xy = _case()
    # at 75 m, q3 (100 m) has place 3 (30 m) within 70 m: included, and every top-1 is correct
    r = recall_at_n(q_desc, db_desc, q_xy, db_xy, n_values=(1,), radius=75.0)
    assert (r.evaluated, r.excluded) == (4, 0)
    assert r[1] == 1.0


def test_recall_n_clipped_and_errors():
    q_desc, db_desc, q_xy, db_xy = _case()
    r = recall_at_n(q_desc, db_desc, q_xy, db_xy, n_values=(25,), radius=2.0)
    assert r[25] == 1.0
    with pytest.raises(ValueError, match="none of the"):
        recall_at_n(q_desc, db_desc, q_xy + 500, db_xy, radius=2.0)


def test_one_percent():
    assert one_percent_n(50) == 1 and one_percent_n(1000) == 10 and one_percent_n(149) == 1 and one_percent_n(151) == 2


def test_faiss_matches_numpy_fallback():
    rng = np.random.default_rng(0)
    db, q = rng.normal(size=(200, 16)).astype(np.float32), rng.normal(size=(30, 16)).astype(np.float32)
    a, b = FlatL2Index(16), FlatL2Index(16, use_faiss=False)
    a.add(db)
    b.add(db)
    da, ia = a.search(q, 5)
    dbb, ib = b.search(q, 5)
    assert (ia == ib).all()
    np.testing.assert_allclose(da, dbb, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(da[:, 0], np.linalg.norm(db[ia[:, 0]] - q, axis=1), rtol=1e-4)


def test_recall_from_retrieval_matches():
    q_desc, db_desc, q_xy, db_xy = _case()
    idx = np.array([[0, 1, 2, 3], [3, 1, 0, 2], [0, 1, 3, 2], [3, 2, 1, 0]])
    r = recall_from_retrieval(idx, q_xy, db_xy, (1, 2, 4), 2.0)
    assert r == pytest.approx({1: 1 / 3, 2: 2 / 3, 4: 1.0})


def test_yaw_errors():
    assert wrap_deg(np.array([190.0, -190.0, 360.0, 45.0])).tolist() == pytest.approx([170, 170, 0, 45])
    err = yaw_errors_deg(np.radians([10.0, 350.0]), np.radians([30.0, 0.0]), np.radians([15.0, 5.0]))
    assert err.tolist() == pytest.approx([5.0, 5.0])
    s = yaw_error_summary(np.array([1.0, 2.0, 3.0, 4.0, 5.0]), np.array([1.0, 100.0, 3.0]))
    assert s["yaw_err_p50"] == 3.0 and s["yaw_err_p25"] == 2.0 and s["yaw_err_p75"] == 4.0
    assert s["yaw_err_all_p50"] == 3.0
