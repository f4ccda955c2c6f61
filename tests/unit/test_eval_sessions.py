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
