"""debug=fast training on the pillar world (the panorama baseline): it beats the chance level and the untrained
model, its logged recall equals a single-process evaluation of its checkpoints, resume (at an epoch end and
mid-epoch) gives the weights of an uninterrupted run, non-finite loss and Hydra typos are reported. (The BEV
model with the yaw loss: tests/integration/test_end_to_end.py.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import lightning as L
import pytest
import torch
from scipy.stats import binomtest

from bevpr.data.inputs import build_datamodule
from bevpr.train import run_training
from bevpr.training.module import NonFiniteLossError, PlaceRecognitionModule
from tests.fixtures.config import REPO, compose_train
from tests.fixtures.training import (
    SimulatedKill,
    assert_same_weights,
    checkpoint,
    evaluate_recall,
    random_ranking_recall,
    tb_scalars,
)


def _cfg(data_root, out, *extra):
    enc = [] if any(e.startswith("encoder=") for e in extra) else ["encoder=panorama"]  # fast baseline
    return compose_train(
        "debug=fast",
        *enc,
        "data.name=tiny_test",
        f"data.root={data_root}",
        "datamodule.panorama_size=[16,64]",
        f"paths.output_dir={out}",
        f"paths.root={out.parent}",
        "callbacks.recall.grid_queries=2",
        "precision=32-true",  # pinned: the recall thresholds below were set on fp32 runs (bf16 has its own tests)
        # pinned too: set on unclipped runs. On 16 queries the count is seed-noisy either way (unclipped seeds 0-2:
        # 8, 4, 7 of 16; clipped at 1.0: 4, 5, 6), so the test keeps the run it was calibrated on.
        "trainer.gradient_clip_val=null",
        *extra,
    )


def _datamodule(module, cfg):
    dm = build_datamodule(cfg.datamodule, module.model.input_spec)
    dm.setup(None)
    return dm


@pytest.fixture(scope="module")
def fast_run(place_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("fast") / "run"
    return out, run_training(_cfg(place_world, out))


def test_fast_run_writes_everything_and_tensorboard_has_recall(fast_run):
    out, m = fast_run
    for f in ("config.yaml", "checkpoints/best.ckpt", "checkpoints/last.ckpt", "test_queries.csv", "data_wait.json"):
        assert (out / f).is_file(), f
    r1 = tb_scalars(out, "val/R@1")
    assert [s for s, _ in r1] == sorted({s for s, _ in r1}) and len(r1) == 2  # one value per epoch
    assert abs(r1[-1][1] - m["val/R@1"]) < 1e-6
    assert tb_scalars(out, "train/active_triplets") and tb_scalars(out, "val/R@1_at_5m")
    ck = checkpoint(out / "checkpoints/best.ckpt")
    assert ck["hyper_parameters"]["cfg"]["backbone"]["name"] == "tiny"  # resolved config inside
    header = (out / "test_queries.csv").read_text().splitlines()[0]
    assert header.startswith("query_id,session,frame_id,x,y,yaw,top_k_db_ids,top_k_dist_m,top_k_desc_dist")
    rows = (out / "test_queries.csv").read_text().splitlines()[1:]
    assert len(rows) == m["test/queries_evaluated"] + m["test/queries_excluded"]
    assert sum(int(r.split(",")[9]) for r in rows) == round(m["test/R@1"] * m["test/queries_evaluated"])
    from bevpr.reporting.table import collect, markdown

    rows = collect([out])
    assert len(rows) == 1 and rows[0]["backbone"] == "tiny" and "test/R@1" in markdown(rows)


def test_logged_recall_equals_a_single_process_evaluation_of_the_checkpoints(fast_run, place_world):
    out, m = fast_run
    cfg = _cfg(place_world, out)
    last = PlaceRecognitionModule.load_from_checkpoint(out / "checkpoints/last.ckpt", weights_only=False)
    dm = _datamodule(last, cfg)
    val = evaluate_recall(last.model, dm.val_set, (1, 5), cfg.data.revisit_radius)
    assert (val[1], val[5]) == pytest.approx((m["val/R@1"], m["val/R@5"]), abs=1e-9)
    best = PlaceRecognitionModule.load_from_checkpoint(out / "checkpoints/best.ckpt", weights_only=False)
    test = evaluate_recall(best.model, dm.test_set, (1, 5), cfg.data.revisit_radius)
    assert (test[1], test[5]) == pytest.approx((m["test/R@1"], m["test/R@5"]), abs=1e-9)
    assert test.evaluated == m["test/queries_evaluated"]


def test_the_tiny_model_beats_chance_and_its_untrained_self(fast_run, place_world):
    """Recall@1 on the validation split: above the expected recall of a random ranking of the database
    (one-sided binomial test, p < 0.05: a model at chance fails it 95% of the time) and above the same network at its initial weights (same seed, same split)."""
    out, m = fast_run
    cfg = _cfg(place_world, out)
    L.seed_everything(int(cfg.seed))  # the initial weights of the run (run_training seeds, then builds)
    untrained = PlaceRecognitionModule(cfg)
    dm = _datamodule(untrained, cfg)
    split, radius = dm.val_set.split, float(cfg.data.revisit_radius)
    qxy, dbxy = split.xy[split.query_idx], split.xy[split.db_idx]
    chance = random_ranking_recall(qxy, dbxy, 1, radius)
    # the binomial tail at the largest per-query chance bounds the tail of the actual per-query chances
    d = ((qxy[:, None] - dbxy[None]) ** 2).sum(-1) ** 0.5
    p_max = (d <= radius).sum(1).max() / len(dbxy)
    n = int(m["val/queries_evaluated"])
    hits = round(m["val/R@1"] * n)
    assert chance < p_max < 0.25 and n >= 12, (chance, p_max, n)  # the fixture is what the test assumes
    assert binomtest(hits, n, p_max, alternative="greater").pvalue < 0.05, (hits, n, chance)
    before = evaluate_recall(untrained.model, dm.val_set, (1,), radius)
    assert before.evaluated == n
    assert hits > round(before[1] * n), (hits, before[1] * n)


def test_resume_matches_uninterrupted_and_same_seed_same_recall(fast_run, place_world, tmp_path):
    a, ma = fast_run  # uninterrupted, 2 epochs
    b = tmp_path / "b"
    stop = "+callbacks.stop._target_=tests.fixtures.training.StopAfterEpoch"
    run_training(_cfg(place_world, b, "test_after_fit=false", stop))
    assert checkpoint(b / "checkpoints/last.ckpt")["epoch"] == 0
    # an independent run with the same seed: same recall after epoch 0
    assert tb_scalars(b, "val/R@1")[0] == tb_scalars(a, "val/R@1")[0]
    mb = run_training(_cfg(place_world, b, "test_after_fit=false", "ckpt_path=last"))
    assert_same_weights(a / "checkpoints/last.ckpt", b / "checkpoints/last.ckpt")
    ca, cb = checkpoint(a / "checkpoints/last.ckpt"), checkpoint(b / "checkpoints/last.ckpt")
    assert ca["global_step"] == cb["global_step"] and ca["epoch"] == cb["epoch"]
    assert ca["lr_schedulers"] == cb["lr_schedulers"]
    assert ca["optimizer_states"][0]["param_groups"][0]["lr"] < 1e-3  # the LR step at epoch 1 happened in both
    assert ma["val/R@1"] == mb["val/R@1"] and ma["val/R@5"] == mb["val/R@5"]


def test_mid_epoch_kill_and_resume_matches_uninterrupted(fast_run, place_world, tmp_path):
    """A run killed at step 6 of epoch 0 (last.ckpt written every 4 steps, so step 4 is on disk) and resumed
    replays none of the 4 batches it has seen and skips none: it ends with the uninterrupted run's weights."""
    a, _ = fast_run
    b = tmp_path / "b"
    every4 = ("callbacks.last.every_n_epochs=null", "+callbacks.last.every_n_train_steps=4", "test_after_fit=false")
    kill = ("+callbacks.kill._target_=tests.fixtures.training.KillAtStep", "+callbacks.kill.step=6")
    with pytest.raises(SimulatedKill):
        run_training(_cfg(place_world, b, *every4, *kill))
    on_disk = checkpoint(b / "checkpoints/last.ckpt")
    assert on_disk["global_step"] == 4 and on_disk["epoch"] == 0
    assert on_disk["PlaceDataModule"]["sampler"] == {"epoch": 0, "start_batch": 4, "seed": 0}
    run_training(_cfg(place_world, b, *every4, "ckpt_path=last"))
    ca, cb = checkpoint(a / "checkpoints/last.ckpt"), checkpoint(b / "checkpoints/last.ckpt")
    assert ca["global_step"] == cb["global_step"] and ca["global_step"] % 4 == 0
    assert_same_weights(a / "checkpoints/last.ckpt", b / "checkpoints/last.ckpt")


def test_non_finite_loss_stops_with_step_and_batch(place_world, tmp_path):
    with pytest.raises(NonFiniteLossError, match=r"global step 0, epoch 0, batch 0"):
        run_training(_cfg(place_world, tmp_path / "nan", "loss.margin=nan"))


def test_cli_typo_names_the_options():
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    r = subprocess.run(
        [sys.executable, "-m", "bevpr.train", "encoder=panoramma"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode != 0
    assert "Available options" in r.stderr and "deformable" in r.stderr


def test_multirun_one_folder_per_run_with_its_own_config(place_world, tmp_path):
    """``-m seed=1,2``: the basic launcher runs both jobs, each in its own folder, each with its own resolved
    config, and the seeds took effect (different initial weights, hence different trained weights)."""
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    over = ["debug=fast", "encoder=panorama", "data.name=tiny_test", f"data.root={place_world}"]
    over += ["datamodule.panorama_size=[16,64]", f"paths.root={tmp_path}", "trainer.max_epochs=1"]
    over += ["trainer.limit_train_batches=2", "test_after_fit=false", "logger=none", "callbacks.recall.grid_queries=0"]
    r = subprocess.run(
        [sys.executable, "-m", "bevpr.train", "-m", *over, "seed=1,2"],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    runs = sorted(p for p in (tmp_path / "multirun").glob("*/*") if p.is_dir())
    assert len(runs) == 2 and runs[0].name.startswith("0_") and runs[1].name.startswith("1_"), runs
    assert "seed=1" in runs[0].name.split(",") and "seed=2" in runs[1].name.split(","), runs
    cfgs = [checkpoint(p / "checkpoints/last.ckpt")["hyper_parameters"]["cfg"] for p in runs]
    assert [c["seed"] for c in cfgs] == [1, 2] and [c["datamodule"]["seed"] for c in cfgs] == [1, 2]
    assert [c["paths"]["output_dir"] for c in cfgs] == [str(p) for p in runs]
    for c in cfgs:
        c.pop("seed"), c["datamodule"].pop("seed")
    # nothing else differs but the run folder (output_dir, checkpoint dirpath, trainer.default_root_dir)
    a, b = (json.dumps(c, sort_keys=True).replace(str(p), "RUN") for c, p in zip(cfgs, runs))
    assert a == b and a.count("RUN") >= 3
    w1, w2 = (checkpoint(p / "checkpoints/last.ckpt")["state_dict"] for p in runs)
    assert any(not (w1[k] == w2[k]).all() for k in w1)


@pytest.mark.parametrize("clip", [None, 1e-3])
def test_grad_norm_is_logged_before_clipping_and_clipping_bounds_the_update(place_world, tmp_path, clip):
    """One plain SGD step (lr 1, no momentum or decay): the update is the gradient, so its norm equals the logged
    train/grad_norm without clipping, and equals gradient_clip_val with it while the logged norm stays the
    unclipped one."""
    out = tmp_path / "run"
    rec = tmp_path / "update.pt"
    cfg = _cfg(
        place_world,
        out,
        "optimizer=sgd",
        "optimizer.lr=1.0",
        "optimizer.momentum=0.0",
        "optimizer.nesterov=false",
        "optimizer.weight_decay=0.0",
        "scheduler=none",
        "trainer.max_epochs=1",
        "trainer.log_every_n_steps=1",
        f"trainer.gradient_clip_val={clip if clip is not None else 'null'}",
        "test_after_fit=false",
        "+callbacks.record._target_=tests.fixtures.training.RecordFirstUpdate",
        f"+callbacks.record.path={rec}",
    )
    run_training(cfg)
    upd = torch.load(rec, weights_only=True)
    step = torch.sqrt(sum(((upd["after"][k] - upd["before"][k]).double() ** 2).sum() for k in upd["before"]))
    (first_step, grad_norm), *_ = tb_scalars(out, "train/grad_norm")
    assert first_step == 0
    if clip is None:
        assert step.item() == pytest.approx(grad_norm, rel=1e-4)
    else:
        assert grad_norm > 100 * clip  # the logged norm is the gradient's, not the clipped one
        assert step.item() == pytest.approx(clip, rel=1e-3)
