"""The synthetic world renders only the regions a stage asks for: a DataModule set up for fit (train, val
regions) must still find the test region when it is set up for test afterwards (what bevpr-train does)."""

from __future__ import annotations

from bevpr.data.inputs import InputSpec, build_datamodule
from tests.fixtures.config import TINY_WORLD, compose_train


def test_fit_then_test_reads_the_test_region(tmp_path):
    cfg = compose_train(f"data.root={tmp_path}", *TINY_WORLD, "datamodule.num_workers=0")
    dm = build_datamodule(cfg.datamodule, InputSpec(kind="images", polar_grid=(16, 32)))
    dm.setup("fit")
    assert set(dm.train_set.split.sessions[0].regions) <= {"train", "val", "buffer"}  # test not rendered yet
    dm.setup("test")
    split = dm.test_set.split
    assert len(split.db_idx) > 0 and len(split.query_idx) > 0
    assert {"test"} == {str(split.sessions[i].regions[f]) for i, f in zip(split.session_id, split.frame)}
