"""Evaluation splits with several query sessions; unknown sessions are refused naming the key."""

import pytest

from bevpr.data.datamodule import PlaceDataModule
from bevpr.data.format import PlaceDatasetError
from tests.fixtures.place_world import data_config, write_place_dataset


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    sessions = {
        "db": {"offset": 0.0},
        "query": {"offset": 0.6, "backward": True},
        "night": {"offset": -0.5},
    }
    return write_place_dataset(tmp_path_factory.mktemp("sess"), sessions=sessions, length=120.0, step=3.0)


def _dm(root, **data):
    return PlaceDataModule(data_config(root, **data), num_workers=0, input="images")


def test_test_split_has_every_query_session_in_order(root):
    dm = _dm(root, test={"database": "db", "queries": ["night", "query"]})
    dm.setup("test")
    sp = dm.test_set.split
    from bevpr.evaluation.split_eval import query_sessions

    assert [n for n, _ in query_sessions(sp)] == ["night", "query"]
    assert {sp.session_name(i) for i in sp.db_idx} == {"db"}
    assert dm.val_set is None and dm.train_set is None  # the test stage reads only what it uses
    assert set(dm.sessions) == {"db", "night", "query"}


def test_single_name_is_accepted_as_a_list(root):
    dm = _dm(root, test={"database": "db", "queries": "night"})
    dm.setup("test")
    assert {dm.test_set.split.session_name(i) for i in dm.test_set.split.query_idx} == {"night"}


def test_unknown_session_names_key_and_known_sessions(root):
    with pytest.raises(
        PlaceDatasetError, match=r"data\.test\.queries: unknown session 'fog'.*\['db', 'query', 'night'\]"
    ):
        _dm(root, test={"database": "db", "queries": ["query", "fog"]}).setup("test")
    with pytest.raises(PlaceDatasetError, match=r"data\.val\.database: unknown session 'map'"):
        _dm(root, val={"database": "map", "queries": ["query"]}).setup("validate")
    with pytest.raises(PlaceDatasetError, match=r"data\.test must name a database session"):
        _dm(root, test={"database": "db", "queries": []}).setup("test")


def test_recall_callback_logs_per_session_and_entry_point_writes_files(root, tmp_path):
    import json

    import lightning as L
    import torch

    from bevpr.evaluation.callbacks import RecallCallback
    from bevpr.reporting.run_files import read_query_table, write_recall_results

    class M(L.LightningModule):  # descriptor = the frame's position: perfect retrieval
        def __init__(self):
            super().__init__()
            self.p = torch.nn.Parameter(torch.zeros(1))

        def test_step(self, batch, batch_idx):
            xy = batch["position"]
            return {"descriptor": torch.cat([xy, torch.zeros_like(xy)], 1), "index": batch["index"]}

    dm = _dm(root, test={"database": "db", "queries": ["query", "night"]})
    cb = RecallCallback(n_values=[1, 5], radii=[2.0, 5.0], grid_queries=0)
    trainer = L.Trainer(accelerator="cpu", logger=False, callbacks=[cb], enable_progress_bar=False)
    res = trainer.test(M(), datamodule=dm, verbose=False)[0]
    assert res["test/R@1"] == res["test/query/R@1"] == 1.0 and res["test/night/R@1"] == 1.0
    assert res["test/night/queries_evaluated"] > 0 and "test/night/R@1_at_5m" in res
    out = write_recall_results(trainer, tmp_path)
    assert set(out) == {"test"} and json.loads((tmp_path / "test_metrics.json").read_text())["test/night/R@1"] == 1.0
    table = read_query_table(tmp_path / "test_queries.csv")
    assert set(table.sessions) == {"query", "night"}
    assert len(table.sessions["night"]["query_id"]) == int(
        res["test/night/queries_evaluated"] + res["test/night/queries_excluded"]
    )


@pytest.mark.parametrize("batch_size", [4, 7])
def test_recall_callback_yaw_error_equals_a_reference_on_all_polar_bevs(root, batch_size):
    """The callback keeps polar BEVs in one preallocated buffer (not per-batch chunks, which fragmented the
    heap): its yaw errors equal evaluate_split's on the whole stack of the module's polar BEVs, for batch
    sizes that do and do not divide the split; over max_polar_mb the yaw error is skipped, not half-done."""
    import lightning as L
    import numpy as np
    import torch

    from bevpr.evaluation.callbacks import RecallCallback
    from bevpr.evaluation.split_eval import evaluate_split

    def polar_of(index):  # a fixed pseudo-random polar BEV per frame (4, 6, 24)
        g = torch.Generator().manual_seed(int(index))
        return torch.randn(4, 6, 24, generator=g)

    class M(L.LightningModule):
        def __init__(self):
            super().__init__()
            self.p = torch.nn.Parameter(torch.zeros(1))

        def test_step(self, batch, batch_idx):
            xy = batch["position"]
            polar = torch.stack([polar_of(i) for i in batch["index"].tolist()])
            return {"descriptor": torch.cat([xy, torch.zeros_like(xy)], 1), "index": batch["index"], "polar_bev": polar}

    dm = _dm(root, test={"database": "db", "queries": ["query", "night"]}, batch_size=batch_size)
    cb = RecallCallback(n_values=[1], radii=[2.0], grid_queries=0, max_polar_mb=64)
    trainer = L.Trainer(accelerator="cpu", logger=False, callbacks=[cb], enable_progress_bar=False)
    res = trainer.test(M(), datamodule=dm, verbose=False)[0]
    split = dm.test_set.split
    idx = np.arange(len(dm.test_set))
    pos = np.stack([dm.test_set[int(i)]["position"].numpy() for i in idx])
    ref = evaluate_split(
        split, idx, np.concatenate([pos, np.zeros_like(pos)], 1), polar=torch.stack([polar_of(i) for i in idx]).half()
    )
    for name in ("query", "night"):
        assert res[f"test/{name}/yaw_err_p50"] == pytest.approx(ref[name].result.metrics["yaw_err_p50"], abs=1e-4)
    small = RecallCallback(n_values=[1], radii=[2.0], grid_queries=0, max_polar_mb=0.01)
    trainer = L.Trainer(accelerator="cpu", logger=False, callbacks=[small], enable_progress_bar=False)
    res = trainer.test(M(), datamodule=dm, verbose=False)[0]
    assert "test/yaw_err_p50" not in res and res["test/R@1"] == 1.0


def test_polar_buffer_grows_past_the_announced_rows_and_drops_over_the_cap():
    """Rows beyond the split's announced size (none announced here) grow the buffer without losing the
    earlier ones; once the stack would pass max_polar_mb everything is dropped, not kept half."""
    import torch

    from bevpr.evaluation.callbacks import RecallCallback

    chunks = [torch.randn(n, 2, 4, 8) for n in (3, 5, 2)]  # 128 B a row in float16
    cb = RecallCallback(max_polar_mb=10 * 128 / 2**20)  # room for exactly 10 rows
    cb._reset(expected_rows=0)
    for c in chunks:
        cb._keep_polar(c)
    assert not cb._polar_dropped and cb._polar_rows == 10
    assert torch.equal(cb._polar_buffer[:10], torch.cat(chunks).half())
    cb._keep_polar(torch.randn(1, 2, 4, 8))  # an 11th row passes the cap
    assert cb._polar_dropped and cb._polar_buffer is None
