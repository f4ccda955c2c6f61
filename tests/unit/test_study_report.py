"""The study report's numbers on fake run folders with known answers: exact McNemar p, Holm inside a table,
the robustness (difference in differences) comparison, the generated conclusions, precision and commit of the
runs, the YAML ``on:`` key, and the sessions a fault draw renders (cache keys; no rendering)."""

import json
from pathlib import Path

import numpy as np
import pytest

from bevpr.study import analysis
from bevpr.study.conclusions import conclusion_paragraph, status
from bevpr.study.report import write_report
from bevpr.study.runner import run_all
from bevpr.study.spec import StudyError, expand_runs, load_study
from tests.fixtures.study_runs import write_run

M = 40


def _hits(idx) -> np.ndarray:
    h = np.zeros(M, bool)
    h[list(idx)] = True
    return h


def _two_arm_study(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "pair.yaml"
    p.write_text(
        "title: pair\nseeds: [0]\narms:\n  a: {train: [encoder=vanilla]}\n  b: {train: [encoder=deformable]}\n"
        "comparisons:\n  - {a: a, b: b, claim: {paper: 'a better, 80 vs 70', expect: a}}\n" + extra
    )
    return p


def test_mcnemar_p_of_a_known_table_and_the_claim_wording(tmp_path):
    """A alone right on 9 queries, B alone on 1, both on 20: exact McNemar p = 2 * P[Bin(10, 1/2) <= 1] = 22/1024."""
    study = load_study(_two_arm_study(tmp_path))
    a, b = expand_runs(study, tmp_path / "runs")
    write_run(a.run_dir, 0, _hits(range(29)), precision="bf16-mixed", config_precision="auto")
    write_run(b.run_dir, 0, _hits([*range(20), 35]), precision="bf16-mixed", config_precision="auto")
    doc = write_report(study, [a, b], tmp_path / "res", "cmd")
    c = doc["comparisons"][0]
    assert (c["mcnemar"][0]["a_only"], c["mcnemar"][0]["b_only"]) == (9, 1)
    assert c["mcnemar"][0]["p"] == pytest.approx(22 / 1024)
    assert c["bootstrap"]["diff"] == pytest.approx(8 / M)
    assert doc["precision"] == ["bf16-mixed"]  # the resolved precision of test_summary.json, not the config's auto
    r1 = {r["label"]: r["metrics"]["R@1"] for r in doc["rows"]}
    assert r1["a"]["k_per_run"] == [29] and r1["a"]["wilson_per_run"][0][0] < 29 / M < r1["a"]["wilson_per_run"][0][1]
    st = status("a", c["bootstrap"]["diff"], c["p_holm"])
    assert st == ("holds" if c["p_holm"] <= 0.05 else "not confirmed")
    md = (tmp_path / "res" / "pair.md").read_text()
    assert "## Conclusion" in md and "Paper: a better, 80 vs 70 (a better than b)." in md and f"**{st}**" in md
    assert "29/40 [" in md  # per-run k/n with its Wilson interval


def test_claim_status_follows_the_direction_and_the_holm_p():
    assert status("a", 0.1, 0.01) == "holds"
    assert status("a", -0.1, 0.01) == "contradicted"
    assert status("b", -0.1, 0.01) == "holds"
    assert status("a", 0.1, 0.2) == "not confirmed"
    assert status("none", 0.1, 0.2) == "consistent" and status("none", -0.1, 0.01) == "inconsistent"


def test_holm_inside_a_table_can_turn_a_raw_rejection_into_no_difference(tmp_path, monkeypatch):
    """Raw bootstrap p 0.01, 0.03, 0.04 over three comparisons -> Holm 0.03, 0.06, 0.06: only the first is a win."""
    p = tmp_path / "three.yaml"
    p.write_text(
        "seeds: [0]\narms:\n  a: {train: [encoder=vanilla]}\n  b: {train: [encoder=deformable]}\n"
        "  c: {train: [encoder=panorama]}\ncomparisons:\n  - {a: a, b: b}\n  - {a: a, b: c}\n  - {a: b, b: c}\n"
    )
    study = load_study(p)
    items = expand_runs(study, tmp_path / "runs")
    for it, k in zip(items, (30, 20, 10)):
        write_run(it.run_dir, 0, np.arange(M) < k)
    raw = iter([0.01, 0.04, 0.03])
    real = analysis.paired_bootstrap

    def fixed_p(*args, **kw):
        return {**real(*args, **kw), "p": next(raw)}

    monkeypatch.setattr(analysis, "paired_bootstrap", fixed_p)
    comps = analysis.comparisons(study, analysis.run_index(items), n_boot=200)
    assert [c["p_holm"] for c in comps] == pytest.approx([0.03, 0.06, 0.06])
    assert comps[0]["verdict"] == "a (test:query) beats b (test:query)"
    assert comps[1]["verdict"].startswith("no significant") and comps[2]["verdict"].startswith("no significant")


def _fault_study(tmp_path: Path) -> Path:
    p = tmp_path / "robust.yaml"
    p.write_text(
        "seeds: [0]\narms:\n  a: {train: [encoder=deformable]}\n  b: {train: [encoder=vanilla]}\n"
        "fault_draws:\n  draws: [0, 1]\n  sessions:\n"
        "    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}\n"
        "comparisons:\n  - {a: a, b: b, on: 'fault_d*:rot2deg'}\n"
        "drops:\n  - {a: a, b: b, clean: test:query, on: ['fault_d*:rot2deg'],\n"
        "     claim: {paper: 'a is robust', expect: a}}\n"
    )
    return p


def test_yaml_on_key_is_kept_and_unknown_keys_are_refused(tmp_path):
    """PyYAML reads a bare `on:` as True; the comparison must still be on the named evaluation."""
    study = load_study(_fault_study(tmp_path))
    assert (study.comparisons[0].a.on, study.comparisons[0].a.session) == ("fault_d*", "rot2deg")
    assert (study.drops[0].a.on, study.drops[0].a_clean.on) == ("fault_d*", "test")
    bad = tmp_path / "bad.yaml"
    bad.write_text("arms:\n  a: {train: [encoder=vanilla]}\ncomparisons:\n  - {a: a, b: a, onn: test:query}\n")
    with pytest.raises(StudyError, match=r"comparisons\[0\]: unknown key\(s\) \['onn'\]"):
        load_study(bad)


def test_robustness_drop_is_a_difference_in_differences_over_the_draws(tmp_path):
    """a: clean 30, faulty 28 / 28 (draws 0, 1): change -2; b: clean 30, faulty 10 / 20: change -15 (draw mean).
    A's change - B's = +13/40, and b's clean-vs-faulty McNemar (draw 0: 20 lost, none gained) p = 2 / 2**20."""
    study = load_study(_fault_study(tmp_path))
    items = expand_runs(study, tmp_path / "runs")
    hits = {("a", "test"): 30, ("a", "fault_d0"): 28, ("a", "fault_d1"): 28}
    hits |= {("b", "test"): 30, ("b", "fault_d0"): 10, ("b", "fault_d1"): 20}
    for it in items:
        sess = "query" if it.evaluation == "test" else "rot2deg"
        write_run(it.run_dir, 0, np.arange(M) < hits[(it.arm, it.evaluation)], session=sess)
    doc = write_report(study, items, tmp_path / "res", "cmd")
    (d,) = doc["drops"]
    assert d["a_change"]["diff"] == pytest.approx(-2 / M) and d["b_change"]["diff"] == pytest.approx(-15 / M)
    assert d["bootstrap"]["diff"] == pytest.approx(13 / M) and d["bootstrap"]["low"] > 0
    assert d["b_fault_recall"] == pytest.approx(15 / M) and d["a_clean_recall"] == pytest.approx(30 / M)
    mc = {m["run"]: m for m in d["b_mcnemar"]}
    assert (mc["seed 0, fault_d0"]["a_only"], mc["seed 0, fault_d0"]["b_only"]) == (20, 0)
    assert mc["seed 0, fault_d0"]["p"] == pytest.approx(2 / 2**20)
    assert d["verdict"] == "a (fault_d*:rot2deg) loses less than b (fault_d*:rot2deg)" and d["p_holm"] <= 0.05
    text = doc["conclusion"]
    assert "Paper: a is robust (a loses less than b)." in text and "**holds**" in text
    md = (tmp_path / "res" / "robust.md").read_text()
    assert "## Robustness (loss from clean to faulty)" in md and "+32.5" in md  # 13/40 in points


def test_conclusion_counts_claims_not_run_yet():
    comps = [
        {"a": "x (test:query)", "b": "y (test:query)", "missing": True, "claim": {"paper": "x > y", "expect": "a"}}
    ]
    text = conclusion_paragraph(comps, [], 0, 6)
    assert "Not answered yet" in text and "not run 1" in text and "0/6 runs done" in text


def test_runner_records_the_commit_of_each_run(tmp_path):
    study = load_study(_two_arm_study(tmp_path))
    items = expand_runs(study, tmp_path / "runs")

    def fake(argv, log_path):
        run_dir = Path(next(a.split("=", 1)[1] for a in argv if a.startswith("hydra.run.dir=")))
        write_run(run_dir, 0, np.arange(M) < 20)
        return 0

    run_all(items, execute=fake, print_fn=lambda s: None)
    rec = json.loads((items[0].run_dir / "study_run.json").read_text())
    from bevpr.reporting.results import git_commit

    assert rec["commit"] == git_commit() and rec["commit"] != ""
    doc = write_report(study, items, tmp_path / "res", "cmd")
    assert doc["run_commits"] == [git_commit()] and doc["runs"][0]["commit"] == git_commit()


def test_fault_draws_render_the_benchmark_sessions_at_draw_0_and_new_rigs_after(tmp_path):
    """robustness_deploy's draw 0 of rot2deg is the benchmark world's rot2deg (same session key: its render is
    reused); draws 1 and 2 are other rigs (other keys, other extrinsics). robustness_train's clean rig is clean
    for a model trained with a rotated query rig."""
    from bevpr.data.synthetic.cache import session_key, synthetic_config
    from bevpr.data.synthetic.faults import perturbed_extrinsics
    from bevpr.study.draws import evaluation_data_config, train_data_config

    deploy = load_study("robustness_deploy")
    evals = {it.evaluation: it for it in expand_runs(deploy, tmp_path) if it.kind == "evaluate" and it.seed == 0}
    world = synthetic_config(train_data_config(("+experiment=table2_vanilla_rgb",)))
    cfgs = {e: synthetic_config(evaluation_data_config(evals[e])) for e in ("fault_d0", "fault_d1", "fault_d2")}
    keys = [session_key(cfgs[e], "rot2deg") for e in ("fault_d0", "fault_d1", "fault_d2")]
    assert keys[0] == session_key(world, "rot2deg") and len(set(keys)) == 3
    faults = [cfgs[e]["world"]["sessions"]["rot2deg"]["faults"] for e in ("fault_d0", "fault_d1")]
    assert faults[1] == {**faults[0], "seed": 1} and faults[0]["rot_sigma_deg"] == 2.0
    T = np.tile(np.eye(4), (4, 1, 1))
    assert not np.allclose(perturbed_extrinsics(T, faults[0]), perturbed_extrinsics(T, faults[1]))
    assert OmegaList(evaluation_data_config(evals["fault_d1"]).test.queries)[:3] == ["rot1deg", "rot2deg", "rot4deg"]

    train = load_study("robustness_train")
    ev = next(it for it in expand_runs(train, tmp_path) if it.kind == "evaluate" and it.arm == "vanilla_rot2")
    cfg = synthetic_config(evaluation_data_config(ev))
    assert cfg["world"]["sessions"]["query"]["faults"]["rot_sigma_deg"] == 2.0  # trained on the rotated rig
    assert cfg["world"]["sessions"]["clean"]["faults"]["rot_sigma_deg"] == 0.0
    assert session_key(cfg, "rot2deg") == session_key(world, "rot2deg")  # the rig it was trained on (draw 0)


def OmegaList(node) -> list:
    from omegaconf import OmegaConf

    return list(OmegaConf.to_container(node))


def test_an_interrupted_study_stops_its_runs_in_flight(tmp_path):
    """Ctrl-C while runs are in flight: the child processes are terminated (no orphan training that a restarted
    study would run a second time into the same folder), and nothing is recorded as done."""
    import sys
    import time

    from bevpr.study import runner

    study = load_study(_two_arm_study(tmp_path))
    items = expand_runs(study, tmp_path / "runs")
    seen = []

    def sleeper(argv, log_path):
        return runner.default_execute([sys.executable, "-c", "import time; time.sleep(60)"], log_path)

    def print_fn(line):
        if not line.startswith("start"):
            return
        if seen:  # the second launch: interrupt once the first child runs
            t0 = time.time()
            while not runner._LIVE and time.time() - t0 < 10:
                time.sleep(0.02)
            seen.extend(runner._LIVE)
            raise KeyboardInterrupt
        seen.append(None)

    t0 = time.time()
    with pytest.raises(KeyboardInterrupt):
        run_all(items, jobs=2, execute=sleeper, print_fn=print_fn)
    procs = [p for p in seen if p is not None]
    assert len(procs) == 1 and procs[0].returncode is not None and procs[0].returncode < 0  # terminated
    assert time.time() - t0 < 30 and not runner._LIVE
    assert not (items[0].run_dir / "study_run.json").exists()


def test_render_plan_lists_each_unit_once_and_sees_the_cache(tmp_path):
    """Draws 0 and 1 of one session are two units with the same frames (same trajectory, another rig); the
    database's test region is listed too; a unit with its COMPLETE marker counts as cached."""
    from bevpr.study.draws import plan_lines, render_plan

    p = tmp_path / "draws.yaml"
    p.write_text(
        f"seeds: [0, 1]\narms:\n  a: {{train: [encoder=vanilla, data.root={tmp_path / 'data'}]}}\n"
        "fault_draws:\n  draws: [0, 1]\n  sessions:\n"
        "    rot2deg: {family: rotation, level: 2, faults: {rot_sigma_deg: 2.0}}\n"
    )
    items = expand_runs(load_study(p), tmp_path / "runs")
    units = render_plan(items)  # 2 seeds x 2 draws read 3 units: db, rot2deg draw 0, rot2deg draw 1
    assert [u.session for u in units] == ["db", "rot2deg", "rot2deg"] and not any(u.cached for u in units)
    assert units[1].frames == units[2].frames > 100 and units[1].key != units[2].key
    (units[1].path).mkdir(parents=True)
    (units[1].path / "COMPLETE").write_text("1\n")
    again = render_plan(items)
    assert [u.cached for u in again] == [False, True, False]
    frames = units[0].frames + units[2].frames
    assert plan_lines(again)[0].startswith(f"renders (test region): 3 session units, 1 cached, 2 to render = {frames}")


def test_yaw_metric_counts_correct_places_with_a_small_yaw_error(tmp_path):
    """Both arms right on the same 30 places (R@1 equal); A's yaw error is under 5 deg on 20 of them, B's on 10:
    on yaw<5, A alone right on 10 queries, B alone on none, exact McNemar p = 2 / 2^10; on R@1 no difference."""
    p = _two_arm_study(tmp_path)
    p.write_text(
        p.read_text().replace(
            "comparisons:\n",
            "comparisons:\n  - {a: a, b: b, metric: 'yaw<5', claim: {paper: 'a heads better', expect: a}}\n",
            1,
        )
    )
    study = load_study(p)
    assert [c.metric.label for c in study.comparisons] == ["yaw<5", "R@1"]
    a, b = expand_runs(study, tmp_path / "runs")
    yaw_a = np.where(np.arange(M) < 20, 1.0, 8.0)
    yaw_b = np.where(np.arange(M) < 10, 4.9, 5.0)  # 5.0 itself is not under 5
    write_run(a.run_dir, 0, _hits(range(30)), yaw_err_deg=yaw_a)
    write_run(b.run_dir, 0, _hits(range(30)), yaw_err_deg=yaw_b)
    doc = write_report(study, [a, b], tmp_path / "res", "cmd")
    yaw, r1 = doc["comparisons"]
    assert yaw["metric"] == "yaw<5" and (yaw["a_recall"], yaw["b_recall"]) == (20 / M, 10 / M)
    assert (yaw["mcnemar"][0]["a_only"], yaw["mcnemar"][0]["b_only"]) == (10, 0)
    assert yaw["mcnemar"][0]["p"] == pytest.approx(2 / 1024)
    assert yaw["bootstrap"]["diff"] == pytest.approx(10 / M)
    assert r1["metric"] == "R@1" and r1["bootstrap"]["diff"] == 0
    rows = {r["label"]: r["metrics"] for r in doc["rows"]}  # the README can show the yaw<5 column
    assert rows["a"]["yaw<5"]["k_per_run"] == [20] and rows["b"]["yaw<5"]["k_per_run"] == [10]
    md = (tmp_path / "res" / "pair.md").read_text()
    assert "| a (test:query) | b (test:query) | yaw<5 | 40 | 50.0 | 25.0 |" in md
    assert "top-1 correct with yaw error < 5 deg on test:query" in md  # the conclusion names the metric

    # a yaw error beyond the place: a wrong top-1 never counts, whatever its yaw error
    write_run(b.run_dir, 0, _hits(range(5)), yaw_err_deg=np.zeros(M))
    doc = write_report(study, [a, b], tmp_path / "res", "cmd")
    assert doc["comparisons"][0]["b_recall"] == 5 / M

    # a run whose test dropped its polar BEVs has no yaw errors: reported in the table, naming the file
    write_run(b.run_dir, 0, _hits(range(30)), yaw_err_deg=np.full(M, np.nan))
    doc = write_report(study, [a, b], tmp_path / "res", "cmd")
    yaw = doc["comparisons"][0]
    assert yaw.get("missing") and "test_queries.csv" in yaw["error"] and "max_polar_mb" in yaw["error"]
    assert "yaw<5" not in {r["label"]: r["metrics"] for r in doc["rows"]}["b"]
    assert doc["comparisons"][1]["bootstrap"]["diff"] == 0  # R@1 needs no yaw: still compared


@pytest.mark.parametrize("bad", ["yaw<0", "R@0", "recall", "yaw<-1", "R@1.5"])
def test_bad_comparison_metric_is_refused_with_the_key(tmp_path, bad):
    p = _two_arm_study(tmp_path)
    p.write_text(p.read_text().replace("{a: a, b: b,", f"{{a: a, b: b, metric: '{bad}',", 1))
    with pytest.raises(StudyError, match=r"comparisons\[0\]\.metric: expected R@n .* or yaw<D"):
        load_study(p)


def test_radius_table_pools_k_and_n_over_the_runs():
    from bevpr.study.report import radius_markdown

    radius = {
        "a": [
            {"seed": 0, "curve": [{"radius_m": 1.0, "k": 3, "n": 4}, {"radius_m": 2.0, "k": 5, "n": 5}]},
            {"seed": 1, "curve": [{"radius_m": 1.0, "k": 1, "n": 4}, {"radius_m": 2.0, "k": 4, "n": 5}]},
        ]
    }
    md = radius_markdown(radius).splitlines()
    assert md[0] == "| arm | runs | 1 m | 2 m |"
    assert md[2] == "| a | 2 | 50.0 (4/8) | 90.0 (9/10) |"


def test_runs_table_marks_a_resumed_run_whose_wall_time_is_its_last_part():
    from bevpr.study.report import runs_markdown

    rows = [
        {"label": "a seed 0", "kind": "train", "status": "done", "wall_s": 540.0, "resumed": False, "commit": "x"},
        {"label": "a seed 1", "kind": "train", "status": "done", "wall_s": 60.0, "resumed": True, "commit": "y"},
    ]
    text = runs_markdown(rows)
    assert "| a seed 0 | train | done | 9.0 min |" in text
    assert "| a seed 1 | train | done | 1.0 min (resumed: its last part only) |" in text
