"""bevpr.study: expansion, skip-finished / resume / failure handling, the report and its test-driven wording.

The train call is mocked (a fake executor writes the run folder a tested training leaves), so these tests run
in about a second; tests at the end check that every committed study composes with Hydra (and on SLURM)."""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from bevpr.study.analysis import verdict
from bevpr.study.report import write_report
from bevpr.study.runner import budget_lines, command, run_all, run_status
from bevpr.study.spec import STUDY_DIR, StudyError, expand_runs, list_studies, load_study
from tests.fixtures.study_runs import write_run

M = 40  # queries, each in its own 10 m place block


def _study(tmp_path: Path, a_hits: int, b_hits: int) -> Path:
    p = tmp_path / "tiny.yaml"
    p.write_text(
        "title: tiny\nquestion: is a better than b?\nseeds: [0]\ncommon: [debug=fast]\n"
        "arms:\n  a: {train: [encoder=vanilla], minutes: 0.1}\n  b: {train: [encoder=deformable], minutes: 0.2}\n"
        "comparisons:\n  - {a: a, b: b}\n"
    )
    (tmp_path / "hits.json").write_text(json.dumps({"a": a_hits, "b": b_hits}))
    return p


class FakeTrain:
    """Stands in for ``python -m bevpr.train``: writes the tested run folder; ``fail`` arms exit 1."""

    def __init__(self, tmp_path: Path, fail: tuple[str, ...] = ()):
        self.hits = json.loads((tmp_path / "hits.json").read_text())
        self.calls: list[list[str]] = []
        self.fail = fail

    def __call__(self, argv: list[str], log_path: Path) -> int:
        self.calls.append(argv)
        run_dir = Path(next(a.split("=", 1)[1] for a in argv if a.startswith("hydra.run.dir=")))
        arm = "a" if "encoder=vanilla" in argv else "b"
        if arm in self.fail:
            (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
            (run_dir / "checkpoints" / "last.ckpt").write_bytes(b"")  # killed after an epoch
            return 1
        k = self.hits[arm]
        write_run(run_dir, 0, np.arange(M) < k)
        return 0


def test_runner_skips_finished_runs_and_reports_progress(tmp_path):
    study = load_study(_study(tmp_path, 36, 20))
    items = expand_runs(study, tmp_path / "runs")
    assert [it.label for it in items] == ["a seed 0", "b seed 0"]
    assert items[0].run_dir != items[1].run_dir and items[0].run_dir.name == "seed0"
    fake, lines = FakeTrain(tmp_path), []
    counts = run_all(items, execute=fake, print_fn=lines.append)
    assert counts == {"done_before": 0, "ran": 2, "failed": 0, "blocked": 0}
    assert any(line.startswith("[1/2] done a seed 0") and "1 left, about" in line for line in lines)
    assert all(run_status(it) == "done" for it in items)
    rec = json.loads((items[0].run_dir / "study_run.json").read_text())
    assert rec["returncode"] == 0 and rec["wall_s"] >= 0
    counts = run_all(items, execute=fake, print_fn=lines.append)  # again: nothing to do
    assert counts["ran"] == 0 and counts["done_before"] == 2 and len(fake.calls) == 2
    # extra overrides are part of a run's identity: other folders
    other = expand_runs(study, tmp_path / "runs", ("trainer.max_epochs=1",))
    assert {it.run_dir for it in other}.isdisjoint({it.run_dir for it in items})
    _, left = budget_lines(other)
    assert left == pytest.approx(0.3)


def test_interrupted_training_resumes_from_its_own_last_ckpt_and_blocks_nothing_else(tmp_path):
    study = load_study(_study(tmp_path, 30, 30))
    items = expand_runs(study, tmp_path / "runs")
    fake = FakeTrain(tmp_path, fail=("a",))
    counts = run_all(items, execute=fake, print_fn=lambda s: None)
    assert counts["failed"] == 1 and counts["ran"] == 1  # b still ran
    assert run_status(items[0]) == "resume"
    argv = command(items[0])
    assert f"ckpt_path={(items[0].run_dir / 'checkpoints' / 'last.ckpt').resolve()}" in argv
    assert "ckpt_path" not in " ".join(command(items[1]))
    fake.fail = ()
    counts = run_all(items, execute=fake, print_fn=lambda s: None)
    assert counts["ran"] == 1 and counts["done_before"] == 1
    assert any(a.startswith("ckpt_path=") for a in fake.calls[-1])


def test_evaluation_of_a_training_without_its_checkpoint_is_blocked_and_budgeted_as_a_retraining(tmp_path):
    """Run files archived without checkpoints (or trained on another machine): the training is done, but its
    evaluation cannot run. It is skipped with a message naming the missing file, and the budget counts the
    training again; once best.ckpt is there, the evaluation runs."""
    from bevpr.study.budget import budget_markdown

    p = tmp_path / "ev.yaml"
    p.write_text(
        "seeds: [0]\narms:\n  a: {train: [encoder=vanilla], minutes: 6}\n"
        "evaluations:\n  night: {overrides: ['data.test.queries=[night]'], minutes: 3}\n"
    )
    study = load_study(p)
    items = expand_runs(study, tmp_path / "runs")
    train, ev = items
    write_run(train.run_dir, 0, np.arange(M) < 30)  # test files, no checkpoints/
    assert run_status(train) == "done" and run_status(ev) == "blocked"
    lines, left = budget_lines(items)
    assert left == pytest.approx(9.0)  # the training again (6) and its evaluation (3)
    assert "checkpoint missing: counted as trained again" in lines[0]
    assert "| ev | 1 | 1 | 1 | 1 | 0 (0 min) | 0.1 | 0.1 |" in budget_markdown(
        [study], tmp_path / "runs", renders=False
    )
    calls, out = [], []
    counts = run_all(items, execute=lambda argv, log: calls.append(argv) or 0, print_fn=out.append)
    assert counts["blocked"] == 1 and counts["ran"] == 0 and calls == []
    ckpt = train.run_dir / "checkpoints" / "best.ckpt"
    assert any(f"{ckpt} is not there" in line and "to retrain it" in line for line in out)
    ckpt.parent.mkdir()
    ckpt.write_bytes(b"")
    assert run_status(ev) == "pending"

    def evaluate(argv, log):
        calls.append(argv)
        write_run(ev.run_dir, 0, np.arange(M) < 20)
        return 0

    counts = run_all(items, execute=evaluate, print_fn=out.append)
    assert counts == {"done_before": 1, "ran": 1, "failed": 0, "blocked": 0}
    assert f"ckpt_path={ckpt.resolve()}" in calls[0] and budget_lines(items)[1] == 0


def test_report_wording_follows_the_paired_test(tmp_path):
    study = load_study(_study(tmp_path, 38, 12))
    items = expand_runs(study, tmp_path / "runs")
    run_all(items, execute=FakeTrain(tmp_path), print_fn=lambda s: None)
    doc = write_report(study, items, tmp_path / "results", "python -m bevpr.study tiny")
    c = doc["comparisons"][0]
    assert c["mcnemar"][0]["a_only"] == 26 and c["mcnemar"][0]["b_only"] == 0
    assert c["bootstrap"]["diff"] == pytest.approx(26 / M) and c["p_holm"] <= 0.05
    assert c["verdict"] == "a (test:query) beats b (test:query)"
    md = (tmp_path / "results" / "tiny.md").read_text()
    assert "**a (test:query) beats b (test:query)**" in md
    r1 = {r["label"]: r["metrics"]["R@1"] for r in doc["rows"]}
    assert (r1["a"]["k"], r1["a"]["n"]) == (38, M) and r1["a"]["wilson"][0] < 0.95 < r1["a"]["wilson"][1]
    assert doc["precision"] == ["bf16-mixed"] and doc["seeds"] == [0] and doc["bevpr_results"] == 1
    if importlib.util.find_spec("matplotlib"):
        assert (tmp_path / "results" / "tiny.png").stat().st_size > 1000


def test_report_says_no_difference_when_the_test_does_not_reject(tmp_path):
    study = load_study(_study(tmp_path, 21, 20))
    items = expand_runs(study, tmp_path / "runs")
    run_all(items, execute=FakeTrain(tmp_path), print_fn=lambda s: None)
    doc = write_report(study, items, tmp_path / "results", "cmd")
    c = doc["comparisons"][0]
    assert c["p_holm"] > 0.05 and c["verdict"].startswith("no significant difference")
    md = (tmp_path / "results" / "tiny.md").read_text()
    assert "**no significant difference between a (test:query) and b (test:query)**" in md and "beats b" not in md


def test_budget_counts_a_shared_training_once(tmp_path):
    from bevpr.study.budget import budget_markdown

    arms = "arms:\n  a: {train: [encoder=vanilla], minutes: 6}\n  b: {train: [encoder=%s], minutes: %d}\n"
    p, q = tmp_path / "tiny.yaml", tmp_path / "tiny2.yaml"
    p.write_text("seeds: [0]\n" + arms % ("deformable", 12))
    q.write_text("seeds: [0]\n" + arms % ("panorama", 30))
    text = budget_markdown([load_study(p), load_study(q)], tmp_path / "runs")
    # tiny: a (6) + b (12) = 0.3 h; tiny2 shares a, adds its own b (30) = 0.5 h: 0.8 h in all
    assert "| tiny | 2 | 0 | 2 | 0 | 0 (0 min) | 0.3 | 0.3 |" in text
    assert "| tiny2 | 2 | 0 | 1 | 0 | 0 (0 min) | 0.5 | 0.5 |" in text
    assert "| **all** | | | | | | **0.8** | 0.8 |" in text and "about 0.8 h" in text
    assert "| a | 6 | estimate | tiny, tiny2 |" in text


def test_same_model_on_two_sessions_is_paired_by_frame_and_position(tmp_path):
    """test:query vs fault_d*:rot2deg of one arm: the same frames of a base-derived session, paired by seed;
    a session whose frames lie elsewhere is refused (not the same queries)."""
    from bevpr.reporting.runs import QuerySetMismatch
    from bevpr.study.analysis import compare_sides, run_index
    from bevpr.study.spec import Side

    p = tmp_path / "s.yaml"
    p.write_text(
        "seeds: [0]\narms:\n  a: {train: [encoder=vanilla]}\nfault_draws:\n  draws: [1]\n  sessions:\n"
        "    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}\n"
    )
    study = load_study(p)
    train, ev = expand_runs(study, tmp_path / "runs")
    write_run(train.run_dir, 0, np.arange(M) < 30)
    write_run(ev.run_dir, 0, np.arange(M) < 10, session="rot2deg")
    index = run_index([train, ev])
    r = compare_sides(study, index, Side("a", "test", "query"), Side("a", "fault_d*", "rot2deg"))
    assert r["mcnemar"][0]["a_only"] == 20 and r["bootstrap"]["diff"] == pytest.approx(20 / M)
    write_run(ev.run_dir, 0, np.arange(M) < 10, session="rot2deg", x0=3.0)  # same ids, other places
    with pytest.raises(QuerySetMismatch, match="lie elsewhere"):
        compare_sides(study, index, Side("a", "test", "query"), Side("a", "fault_d*", "rot2deg"))


def test_verdict_direction_and_threshold():
    assert verdict("A", "B", -0.1, 0.01) == "B beats A"
    assert verdict("A", "B", 0.1, 0.051).startswith("no significant")
    assert verdict("A", "B", 0.0, 0.0).startswith("no significant")


def test_bad_study_files_are_refused_with_the_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("arms:\n  a: {train: [encoder=vanilla]}\ncomparisons:\n  - {a: a, b: zz}\n")
    with pytest.raises(StudyError, match=r"comparisons.b.*unknown arm 'zz'"):
        load_study(p)
    p.write_text("arms:\n  a: {train: encoder=vanilla}\n")
    with pytest.raises(StudyError, match=r"arms.a.train: expected a list"):
        load_study(p)
    with pytest.raises(StudyError, match="no such study"):
        load_study("no_such_study")


def test_a_study_extends_another_and_replaces_its_arm_set(tmp_path):
    """``extends``: mappings merge key by key (fault sessions inherited, one key changed), lists replace,
    and the child's arms replace the parent's whole (the parent's arm must not be trained too)."""
    (tmp_path / "base.yaml").write_text(
        "title: base\nseeds: [0, 1]\ncommon: [debug=fast]\narms:\n  a: {train: [encoder=vanilla]}\n"
        "fault_draws:\n  draws: [0, 1]\n  minutes: 2.0\n  sessions:\n"
        "    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}\n"
        "table: [test:query, 'fault_d*:rot2deg']\n"
    )
    (tmp_path / "child.yaml").write_text(
        "extends: base\ntitle: child\narms:\n  b: {train: [encoder=deformable]}\nfault_draws: {minutes: 5.0}\n"
        "comparisons:\n  - {a: b, b: b, a_on: 'fault_d*:rot2deg', b_on: test:query}\n"
    )
    child, base = load_study(tmp_path / "child.yaml", tmp_path), load_study(tmp_path / "base.yaml", tmp_path)
    assert child.title == "child" and list(child.arms) == ["b"] and child.seeds == (0, 1)
    assert child.common == base.common and child.table == base.table
    assert {n: (e.overrides, e.levels) for n, e in child.evaluations.items()} == {
        n: (e.overrides, e.levels) for n, e in base.evaluations.items()
    }
    assert child.evaluations["fault_d1"].minutes == 5.0 and base.evaluations["fault_d1"].minutes == 2.0
    assert {it.arm for it in expand_runs(child, tmp_path / "runs")} == {"b"}


def test_bad_extends_is_refused_with_the_file_and_key(tmp_path):
    (tmp_path / "x.yaml").write_text("extends: nowhere\narms:\n  a: {train: [encoder=vanilla]}\n")
    with pytest.raises(StudyError, match=r"x.yaml: extends: no study 'nowhere'"):
        load_study(tmp_path / "x.yaml", tmp_path)
    (tmp_path / "x.yaml").write_text("extends: y\narms:\n  a: {train: [encoder=vanilla]}\n")
    (tmp_path / "y.yaml").write_text("extends: x\n")
    with pytest.raises(StudyError, match=r"extends itself through x -> y -> x"):
        load_study(tmp_path / "x.yaml", tmp_path)
    (tmp_path / "x.yaml").write_text("extends: [y]\n")
    with pytest.raises(StudyError, match=r"x.yaml: extends: expected the name of another study"):
        load_study(tmp_path / "x.yaml", tmp_path)


def test_robustness_deploy_12ep_has_the_fault_sessions_of_robustness_deploy():
    """The 12-epoch study inherits its parent's fault rigs: the same evaluations, so the plots are comparable."""
    deploy, long = load_study("robustness_deploy"), load_study("robustness_deploy_12ep")
    assert set(long.arms) == {"vanilla_rgb_12ep", "deformable_rgb_12ep"}
    assert {n: e.overrides for n, e in long.evaluations.items()} == {
        n: e.overrides for n, e in deploy.evaluations.items()
    }
    assert long.table == deploy.table and long.raw["fault_draws"]["units"] == deploy.raw["fault_draws"]["units"]


def test_committed_studies_compose_and_their_fault_sessions_resolve():
    """Every training of every study composes with Hydra; every evaluation's data overrides give a valid world."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from bevpr.data.synthetic.sessions import session_specs

    names = list_studies()
    assert {"vanilla_vs_deformable", "robustness_deploy", "robustness_train", "representation"} <= set(names)
    composed, checked = {}, set()
    with initialize_config_dir(config_dir=str(STUDY_DIR.parent), version_base="1.3"):
        for name in names:
            study = load_study(name)
            for it in expand_runs(study, Path("unused")):
                if it.kind == "scan_context" or (it.seed or 0) > 0:
                    continue
                train = it.parent.overrides if it.kind == "evaluate" else it.overrides
                if train not in composed:
                    composed[train] = compose("train", overrides=list(train))
                if it.kind != "evaluate" or (train, it.overrides) in checked:
                    continue
                checked.add((train, it.overrides))
                cfg = OmegaConf.create(OmegaConf.to_container(composed[train].data, resolve=False))
                for o in it.overrides:
                    k, v = o.lstrip("+").split("=", 1)
                    OmegaConf.update(cfg, k.removeprefix("data."), yaml_value(v), merge=True)
                specs = session_specs(OmegaConf.to_container(cfg.world, resolve=True))
                for s in OmegaConf.to_container(cfg.test.queries):
                    assert s in specs, (name, it.evaluation, s)
    deploy = load_study("robustness_deploy")
    levels = deploy.evaluations["fault_d2"].levels
    assert len(deploy.evaluations) == 3 and levels["rot4deg"] == ("rotation", 4.0)
    assert "+data.world.sessions.rot4deg.faults.seed=2" in deploy.evaluations["fault_d2"].overrides


def yaml_value(v: str):
    import yaml

    return yaml.safe_load(v)


def test_slurm_launcher_composes(tmp_path):
    """--launcher submitit_slurm: each run is a one-job Hydra multirun through the submitit launcher."""
    from hydra import compose, initialize_config_dir

    study = load_study("vanilla_vs_deformable")
    it = expand_runs(study, tmp_path)[0]
    argv = command(it, launcher="submitit_slurm")
    assert argv[1:3] == ["-m", "bevpr.train"] and "-m" in argv[3:] and "hydra/launcher=submitit_slurm" in argv
    assert f"hydra.sweep.dir={it.run_dir.resolve().parent}" in argv and not any("hydra.run.dir" in a for a in argv)
    hydra_args = [a for a in argv[3:] if a not in ("-m",)]
    with initialize_config_dir(config_dir=str(STUDY_DIR.parent), version_base="1.3"):
        cfg = compose("train", overrides=hydra_args, return_hydra_config=True)
    assert "SlurmLauncher" in cfg.hydra.launcher._target_
    assert cfg.hydra.sweep.subdir == "seed0"


def test_only_runs_the_chosen_arm_and_seed_and_refuses_unknown_ones(tmp_path):
    """--only b:1 runs b's seed-1 training and its evaluation, nothing else; the report still sees every run."""
    from bevpr.study.spec import select_runs

    p = tmp_path / "two.yaml"
    p.write_text(
        "seeds: [0, 1]\narms:\n  a: {train: [encoder=vanilla]}\n  b: {train: [encoder=deformable]}\n"
        "evaluations:\n  night: {overrides: ['data.test.queries=[night]'], sessions: [night]}\n"
    )
    study = load_study(p)
    every = {study.name: expand_runs(study, tmp_path / "runs")}
    chosen = select_runs([study], every, ["b:1"])[study.name]
    assert sorted((it.arm, it.seed, it.evaluation) for it in chosen) == [("b", 1, "night"), ("b", 1, "test")]
    assert len(select_runs([study], every, ["a"])[study.name]) == 4  # both seeds, each trained and evaluated
    assert select_runs([study], every, [])[study.name] == every[study.name]
    with pytest.raises(StudyError, match=r"--only c: no study here has an arm 'c' \(known: a, b\)"):
        select_runs([study], every, ["c"])
    with pytest.raises(StudyError, match=r"--only a:2: expected ARM or ARM:SEED with a seed of \[0, 1\]"):
        select_runs([study], every, ["a:2"])


def test_only_on_the_command_line_names_the_bad_arm(tmp_path, capsys):
    from bevpr.study.__main__ import main

    p = tmp_path / "one.yaml"
    p.write_text("seeds: [0]\narms:\n  a: {train: [encoder=vanilla]}\n")
    assert main([str(p), "--only", "z", "--root", str(tmp_path / "runs"), "--dry-run"]) == 2
    assert "--only z: no study here has an arm 'z'" in capsys.readouterr().err
    assert main([str(p), "--only", "a:0", "--root", str(tmp_path / "runs"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "pending" in out and "a seed 0" in out
