"""bevpr.study.recipe: a training that would join an arm's folder with another recipe is refused, with the keys."""

from pathlib import Path

import yaml

from bevpr.config_legacy import LEGACY_VALUES
from bevpr.study.recipe import compose_train_config, config_differences, recipe_drift, reference_config
from bevpr.study.runner import run_all
from bevpr.study.spec import RunItem, expand_runs, load_study


def test_differences_name_the_key_and_both_values_and_skip_places_and_seeds():
    old = {"seed": 0, "paths": {"output_dir": "/a"}, "trainer": {"max_epochs": 3}, "lr": 1e-3}
    new = {"seed": 1, "paths": {"output_dir": "/b"}, "trainer": {"max_epochs": 12}, "lr": 1e-3}
    assert config_differences(new, old) == ["trainer.max_epochs: 12 (now) vs 3"]
    assert config_differences({**new, "extra": 1}, new) == ["extra: 1 (now) vs '<absent>'"]
    assert config_differences(new, {**new, "gone": 2}) == ["gone: '<absent>' (now) vs 2"]


def test_a_newer_option_matches_older_configs_only_at_its_legacy_value():
    old = {"model": {"num_rings": 40}}
    assert LEGACY_VALUES["model.spectrum_centring"] is False
    assert config_differences({"model": {"num_rings": 40, "spectrum_centring": False}}, old) == []
    assert config_differences({"model": {"num_rings": 40, "spectrum_centring": True}}, old) == [
        "model.spectrum_centring: True (now) vs '<absent>'"
    ]


def test_reference_is_the_own_config_then_a_finished_sibling(tmp_path):
    arm = tmp_path / "arm-1234"
    for s in ("seed0", "seed1", "seed2"):
        (arm / s).mkdir(parents=True)
    (arm / "seed1" / "config.yaml").write_text("seed: 1\n")
    (arm / "seed0" / "config.yaml").write_text("seed: 0\n")
    (arm / "seed1" / "test_summary.json").write_text("{}")
    assert reference_config(arm / "seed2") == arm / "seed1" / "config.yaml"  # the finished one
    assert reference_config(arm / "seed0") == arm / "seed0" / "config.yaml"  # a resume: its own
    assert reference_config(tmp_path / "other" / "seed0") is None


def test_drift_with_hydra_composition_and_a_pin(tmp_path):
    """A seed trained before spectrum centring existed (its config lacks the keys) refuses a centred sibling,
    and accepts one pinned to the old head; a changed value of an existing key is refused either way."""
    arm = tmp_path / "a-0000"
    old = compose_train_config(("debug=fast", "model.spectrum_centring=false", "seed=0"))
    del old["model"]["spectrum_centring"], old["aggregator"]["centre"]
    (arm / "seed0").mkdir(parents=True)
    (arm / "seed0" / "config.yaml").write_text(yaml.safe_dump(old))
    why = recipe_drift(arm / "seed1", ("debug=fast", "seed=1"))
    assert [w.split(": ", 1)[1] for w in why] == [
        "aggregator.centre: True (now) vs '<absent>'",
        "model.spectrum_centring: True (now) vs '<absent>'",
    ] and str(arm / "seed0" / "config.yaml") in why[0]
    assert recipe_drift(arm / "seed1", ("debug=fast", "model.spectrum_centring=false", "seed=1")) == []
    why = recipe_drift(arm / "seed1", ("debug=fast", "model.spectrum_centring=false", "trainer.max_epochs=5", "seed=1"))
    n = old["trainer"]["max_epochs"]
    assert [w.split(": ", 1)[1] for w in why] == [
        f"scheduler.max_epochs: 5 (now) vs {n}",
        f"trainer.max_epochs: 5 (now) vs {n}",
    ]


def test_pinned_overrides_reach_the_trainings_but_not_the_folder_names(tmp_path):
    body = "title: t\nseeds: [0]\ncommon: [debug=fast]\narms:\n  a: {train: [encoder=vanilla], minutes: 1}\n"
    plain, pinned = tmp_path / "plain.yaml", tmp_path / "pinned.yaml"
    plain.write_text(body)
    pinned.write_text(body + "pinned: [model.spectrum_centring=false]\n")
    (p,), (q,) = expand_runs(load_study(plain), tmp_path), expand_runs(load_study(pinned), tmp_path)
    assert p.run_dir == q.run_dir
    assert "model.spectrum_centring=false" in q.overrides and "model.spectrum_centring=false" not in p.overrides
    # the arm's (and the command line's) own value of a pinned key comes later, so it wins
    assert q.overrides.index("model.spectrum_centring=false") < q.overrides.index("encoder=vanilla")
    (r,) = expand_runs(load_study(pinned), tmp_path, extra=("model.spectrum_centring=true",))
    assert r.overrides.index("model.spectrum_centring=false") < r.overrides.index("model.spectrum_centring=true")


def test_runner_refuses_a_drifting_training_and_skips_its_evaluation(tmp_path):
    train = RunItem("train", "a", 1, "test", tmp_path / "a-0" / "seed1", ("seed=1",), 1.0)
    ev = RunItem("evaluate", "a", 1, "night", train.run_dir / "eval" / "night", (), 1.0, parent=train)
    ran, out = [], []
    counts = run_all(
        [train, ev],
        execute=lambda argv, log: ran.append(argv) or 0,
        print_fn=out.append,
        drift=lambda run_dir, overrides: [f"{run_dir.parent}/seed0/config.yaml: precision: '32-true' (now) vs 'bf16'"],
    )
    assert ran == [] and counts["blocked"] == 2 and counts["ran"] == 0
    text = "\n".join(out)
    assert "precision: '32-true' (now) vs 'bf16'" in text and "pinned:" in text and str(Path(tmp_path / "a-0")) in text
