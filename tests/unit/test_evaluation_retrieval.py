"""evaluate_retrieval (hand case and a reference loop), per-session split evaluation, run files round trip."""

import json
from dataclasses import dataclass

import numpy as np
import pytest

from bevpr.evaluation.recall import recall_at_n
from bevpr.evaluation.retrieval import SessionEval, evaluate_retrieval, flat_metrics
from bevpr.evaluation.split_eval import evaluate_split
from bevpr.reporting.run_files import read_query_table, write_stage_files


def _case():
    db_xy = np.array([[0.0, 0], [10, 0], [20, 0], [30, 0]])
    db_desc = np.eye(4, dtype=np.float32)
    # q0 correct at 1; q1 at 2; q2 at 4; q3 (100, 0) has no positive within 2 m (nearest 70 m)
    q_xy = np.array([[0.5, 0], [10, 1], [21, 0], [100, 0]])
    q_desc = np.array([[1, 0, 0, 0], [0, 0.5, 0, 0.9], [0.9, 0.6, 0.1, 0.3], [0, 0, 0, 1]], dtype=np.float32)
    return db_desc, q_desc, db_xy, q_xy


def test_hand_case_metrics_counts_and_table():
    r = evaluate_retrieval(*_case(), n_values=(1, 2, 4), radii=(2.0, 75.0), top_k=3)
    assert r.counts["R@1"] == (1, 3) and r.counts["R@2"] == (2, 3) and r.counts["R@4"] == (3, 3)
    assert r.metrics["R@2"] == pytest.approx(2 / 3)
    assert (r.metrics["queries_evaluated"], r.metrics["queries_excluded"]) == (3, 1)
    assert r.metrics["n@1%"] == 1 and r.counts["R@1%"] == r.counts["R@1"]
    # 75 m: the far query joins (its nearest place is 70 m away) and its top-1 (place 3) is correct
    assert r.metrics["queries_evaluated_at_75m"] == 4 and r.counts["R@1_at_75m"] == (4, 4)
    q = r.queries
    assert q["has_positive"].tolist() == [True, True, True, False]
    assert q["nearest_positive_m"] == pytest.approx([0.5, 1.0, 1.0, 70.0])
    assert q["first_correct_rank"].tolist() == [1, 2, 4, 0]
    assert q["top_k"].shape == (4, 4) and q["top1_correct"].tolist() == [True, False, False, False]
    for key in ("R@1", "R@2", "R@1_at_75m"):
        correct, evaluated = r.hits(key)
        assert (int(correct[evaluated].sum()), int(evaluated.sum())) == r.counts[key]


def test_matches_recall_at_n_on_random_data():
    rng = np.random.default_rng(0)
    db_xy = rng.uniform(0, 60, (300, 2))
    q_xy = rng.uniform(0, 60, (80, 2))
    db_d = rng.normal(size=(300, 8)).astype(np.float32)
    # descriptors informative about position: the query's nearest database place plus noise
    near = np.argmin(np.linalg.norm(q_xy[:, None] - db_xy[None], axis=-1), axis=1)
    q_d = db_d[near] + 0.8 * rng.normal(size=(80, 8)).astype(np.float32)
    for radius in (2.0, 5.0):
        ref = recall_at_n(q_d, db_d, q_xy, db_xy, n_values=(1, 5, 10), radius=radius)
        r = evaluate_retrieval(db_d, q_d, db_xy, q_xy, n_values=(1, 5, 10), radii=(radius,), revisit_radius=radius)
        assert [r.metrics[f"R@{n}"] for n in (1, 5, 10)] == pytest.approx([ref[1], ref[5], ref[10]])
        assert r.metrics["queries_evaluated"] == ref.evaluated
        # reference loop for R@5 at the radius
        hit = [
            np.linalg.norm(db_xy[np.argsort(np.linalg.norm(db_d - q_d[i], axis=1))[:5]] - q_xy[i], axis=1).min()
            <= radius
            for i in range(80)
            if np.linalg.norm(db_xy - q_xy[i], axis=1).min() <= radius
        ]
        assert r.metrics[f"R@5_at_{radius:g}m"] == pytest.approx(np.mean(hit))
    assert 0.0 < r.metrics["R@1"] < 1.0  # the case is neither trivial nor hopeless


def test_errors_name_the_problem():
    db_desc, q_desc, db_xy, q_xy = _case()
    with pytest.raises(ValueError, match="none of the 4 queries"):
        evaluate_retrieval(db_desc, q_desc, db_xy, q_xy + 500)
    with pytest.raises(ValueError, match="positions"):
        evaluate_retrieval(db_desc, q_desc, db_xy[:3], q_xy)


@dataclass
class _S:
    name: str


class _FakeSplit:
    """Database (session db) at x = 0, 1, ..., 19; session a at the same places, session b shifted 50 m
    (no positives) except its last two frames."""

    def __init__(self):
        self.sessions = [_S("db"), _S("a"), _S("b")]
        x = np.arange(20.0)
        bx = np.concatenate([x[:-2] + 50, x[-2:]])
        self.xy = np.stack([np.concatenate([x, x + 0.3, bx]), np.zeros(60)], 1)
        self.yaw = np.zeros(60)
        self.session_id = np.repeat([0, 1, 2], 20)
        self.is_query = self.session_id > 0
        self.db_idx, self.query_idx = np.flatnonzero(~self.is_query), np.flatnonzero(self.is_query)

    def frame_name(self, i):
        return f"{self.sessions[self.session_id[i]].name}/{i % 20:06d}"

    def frame_id(self, i):
        return i % 20


def test_evaluate_split_per_session_and_run_files_round_trip(tmp_path):
    split = _FakeSplit()
    desc = np.eye(20, dtype=np.float32)[np.arange(60) % 20]  # every query's descriptor = its frame's place
    desc[20:40] = desc[20:40][::-1]  # session a: reversed descriptors -> mostly wrong
    evals = evaluate_split(split, np.arange(60), desc, n_values=(1, 5), radii=(2.0, 5.0), top_k=5)
    assert list(evals) == ["a", "b"]
    a, b = evals["a"].result, evals["b"].result
    assert a.counts["R@1"][1] == 20 and b.counts["R@1"] == (2, 2)
    assert evals["b"].query_id[0] == "b/000000" and evals["a"].db_ids[3] == "db/000003"
    m = flat_metrics("test", evals)
    assert m["test/R@1"] == m["test/a/R@1"] == a.metrics["R@1"] and m["test/b/R@1"] == 1.0
    flat = write_stage_files(tmp_path, "test", evals)
    assert json.loads((tmp_path / "test_metrics.json").read_text()) == pytest.approx(flat)
    summary = json.loads((tmp_path / "test_summary.json").read_text())
    row = summary["sessions"]["b"]["R@1"]
    assert (row["k"], row["n"], row["radius_m"]) == (2, 2, 2.0) and row["wilson"][1] == 1.0
    assert summary["sessions"]["a"]["R@1_at_5m"]["n"] == 20
    # recall recomputed from the CSV equals the metric (excluded queries are marked)
    table = read_query_table(tmp_path / "test_queries.csv")
    ids, hits = table.hits("b")
    assert len(table.sessions["b"]["query_id"]) == 20 and list(ids) == ["b/000018", "b/000019"] and hits.all()
    assert table.hits("a")[1].mean() == pytest.approx(a.metrics["R@1"])
    assert table.sessions["b"]["nearest_positive_m"][0] == pytest.approx(31.0)
    with pytest.raises(KeyError, match="no queries of session 'c'"):
        table.hits("c")
    assert not list(tmp_path.glob(".*tmp"))  # atomic writes leave no temporary file


def test_branches_and_yaw_error_of_the_top1_pairs():
    from bevpr.reporting.run_files import session_summary

    rng = np.random.default_rng(0)
    db_xy = np.stack([np.arange(12.0) * 5, np.zeros(12)], 1)
    db_desc = np.eye(12, dtype=np.float32)
    S, k = 32, 3  # query rigs yawed by +3 sectors: their polar BEVs are the database's rolled by -3 sectors
    db_polar = rng.random((12, 2, 4, S)).astype(np.float32)
    q_polar = np.roll(db_polar, -k, axis=-1)
    db_yaw = rng.uniform(-3, 3, 12)
    q_yaw = db_yaw + k * 2 * np.pi / S
    branch_db = {"lidar": np.eye(12, dtype=np.float32), "visual": np.eye(12, dtype=np.float32)}
    branch_q = {"lidar": np.eye(12, dtype=np.float32), "visual": np.eye(12, dtype=np.float32)[::-1].copy()}
    r = evaluate_retrieval(
        db_desc,
        db_desc.copy(),
        db_xy,
        db_xy + [0.5, 0],
        db_yaw=db_yaw,
        q_yaw=q_yaw,
        db_polar=db_polar,
        q_polar=q_polar,
        db_branches=branch_db,
        q_branches=branch_q,
    )
    assert r.metrics["R@1"] == 1.0 and r.metrics["yaw_err_p50"] < 1.0 and r.metrics["yaw_err_all_p50"] < 1.0
    assert np.nanmax(r.queries["yaw_err_deg"]) < 1.0
    assert r.counts["branch_lidar/R@1"] == (12, 12) and r.counts["branch_visual/R@1"] == (0, 12)
    ev = SessionEval("q", r, np.arange(12).astype(str), np.arange(12), db_xy, q_yaw, np.arange(12).astype(str))
    summ = session_summary(ev)
    assert summ["branch_visual/R@1"]["k"] == 0 and summ["branch_lidar/R@5"]["k"] == 12
