"""Run folders -> compare (refusals, McNemar per seed), seed aggregation, results tables, README regeneration."""

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from bevpr.evaluation.retrieval import SessionEval, evaluate_retrieval
from bevpr.reporting import readme
from bevpr.reporting.compare import compare_runs
from bevpr.reporting.results import git_commit, markdown_table, read_results, results_doc, write_results
from bevpr.reporting.run_files import write_stage_files
from bevpr.reporting.runs import QuerySetMismatch, find_runs, group_key
from bevpr.reporting.table import aggregate

DB_XY = np.stack([np.arange(40.0), np.zeros(40)], 1)


def _run(path, seed, correct, encoder="deformable", q_xy=None):
    """A tested run folder whose query i is localized at top-1 iff correct[i] (40 queries on the db line)."""
    q_xy = DB_XY + [0.3, 0.0] if q_xy is None else q_xy
    db_desc = np.eye(40, dtype=np.float32)
    m = len(q_xy)
    q_desc = db_desc[np.where(correct, np.arange(m), (np.arange(m) + 20) % 40)]
    res = evaluate_retrieval(db_desc, q_desc, DB_XY, q_xy, n_values=(1, 5), radii=(2.0,), top_k=5)
    ev = SessionEval(
        "query",
        res,
        np.array([f"query/{i}" for i in range(len(q_xy))]),
        np.arange(len(q_xy)),
        q_xy,
        np.zeros(len(q_xy)),
        np.array([f"db/{i}" for i in range(40)]),
    )
    path.mkdir(parents=True)
    write_stage_files(path, "test", {"query": ev})
    cfg = {
        "seed": seed,
        "encoder": {"_target_": f"x.{encoder}"},
        "backbone": {"name": "tiny"},
        "paths": {"o": str(path)},
    }
    (path / "config.yaml").write_text(yaml.safe_dump(cfg))
    return path


def test_compare_mcnemar_per_seed_and_refusal(tmp_path):
    a_ok = np.ones(40, bool)
    b_ok = np.ones(40, bool)
    b_ok[::7] = False  # B loses 6 queries (in every 10 m block), wins none
    for s in (0, 1):
        _run(tmp_path / "A" / f"s{s}", s, a_ok)
        _run(tmp_path / "B" / f"s{s}", s, b_ok)
    a, b = find_runs(tmp_path / "A"), find_runs(tmp_path / "B")
    assert [r.seed for r in a] == [0, 1]
    res = compare_runs(a, b, n_boot=2000)["query"]
    assert [(m["seed"], m["a_only"], m["b_only"]) for m in res["mcnemar"]] == [(0, 6, 0), (1, 6, 0)]
    assert res["mcnemar"][0]["p"] == pytest.approx(2 * 0.5**6)
    assert res["bootstrap"]["diff"] == pytest.approx(6 / 40) and res["bootstrap"]["low"] > 0
    assert res["a"]["k"] == [40, 40] and res["b"]["k"] == [34, 34] and res["p_holm"] == res["bootstrap"]["p"]
    # a run on other queries (shifted: different evaluated set) is refused
    _run(tmp_path / "C", 0, a_ok[:30], q_xy=DB_XY[:30] + [0.3, 0.0])
    with pytest.raises(QuerySetMismatch, match="different queries .*40 vs 30"):
        compare_runs(a, find_runs(tmp_path / "C"))


def test_compare_cli_refuses_with_clear_message(tmp_path, capsys):
    from bevpr.compare import main

    _run(tmp_path / "A", 0, np.ones(40, bool))
    _run(tmp_path / "C", 0, np.ones(30, bool), q_xy=DB_XY[:30] + [0.3, 0.0])
    assert main([str(tmp_path / "A"), str(tmp_path / "C")]) == 2
    assert "different queries" in capsys.readouterr().err
    assert main([str(tmp_path / "A"), str(tmp_path / "A"), "--boot", "200"]) == 0
    assert "| query | 100.0 (40 of 40)" in capsys.readouterr().out


def test_aggregate_mean_std_over_seeds_and_groups(tmp_path):
    oks = [np.arange(40) < 30, np.arange(40) < 34, np.arange(40) < 38]
    for s, ok in enumerate(oks):
        _run(tmp_path / "def" / f"s{s}", s, ok)
    _run(tmp_path / "van" / "s0", 0, np.arange(40) < 20, encoder="vanilla")
    rows = aggregate(find_runs(tmp_path), metrics=("R@1", "R@5"))
    assert len(rows) == 2
    d = next(r for r in rows if r["seeds"] == [0, 1, 2])["metrics"]["R@1"]
    r1 = np.array([30, 34, 38]) / 40
    assert d["value"] == pytest.approx(r1.mean()) and d["std"] == pytest.approx(r1.std(ddof=1))
    assert (d["k"], d["n"], d["n_seeds"], d["wilson"]) == (34.0, 40, 3, None)
    assert d["block"][0] < r1.mean() < d["block"][1]
    v = next(r for r in rows if r["seeds"] == [0])["metrics"]["R@1"]
    assert (v["k"], v["n"], v["std"]) == (20, 40, None) and v["wilson"][0] < 0.5 < v["wilson"][1]
    table = markdown_table(results_doc("t", rows, command="cmd"), ["R@1", "R@1%"])
    assert "85.0 +- 10.0 (34.0/40, 3 seeds) [" in table and "50.0 (20/40) [" in table
    assert "R@1%" not in table.splitlines()[0]  # |db| = 40: R@1% is R@1


def test_results_file_and_readme_regeneration(tmp_path, capsys):
    rows = [{"label": "m", "session": "query", "seeds": [0], "extra": {}, "metrics": {}}]
    rows[0]["metrics"]["R@1"] = {"value": 0.5, "std": None, "k": 5, "n": 10, "block": [0.2, 0.8], "n_seeds": 1}
    write_results(tmp_path / "res" / "a.json", results_doc("t", rows, command="python -m x"))
    assert read_results(tmp_path / "res" / "a.json")["rows"] == rows
    doc = tmp_path / "README.md"
    doc.write_text("# T\n<!-- results: res/a.json columns=R@1 -->\nstale\n<!-- /results -->\ntail\n")
    assert readme.main([str(doc), "--check"]) == 1 and "stale" in doc.read_text()
    assert readme.main([str(doc)]) == 0
    once = doc.read_text()
    assert "| m | query | 50.0 (5/10) [20.0, 80.0] |" in once and once.endswith("<!-- /results -->\ntail\n")
    assert readme.main([str(doc)]) == 0 and doc.read_text() == once  # idempotent
    assert readme.main([str(doc), "--check"]) == 0
    doc.write_text(once.replace("res/a.json", "res/missing.json"))
    capsys.readouterr()
    assert readme.main([str(doc)]) == 2
    err = capsys.readouterr().err
    assert "README.md" in err and "res/missing.json: results file not found" in err
    (tmp_path / "res" / "bad.json").write_text(json.dumps({"rows": []}))
    with pytest.raises(Exception, match="not a bevpr results file"):
        read_results(tmp_path / "res" / "bad.json")


def test_repository_readme_tables_are_up_to_date():
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    assert readme.main([str(root / "README.md"), "--check"]) == 0, "run python -m bevpr.reporting.readme"


def test_repository_performance_doc_tables_are_up_to_date():
    from tests.fixtures.scripts import EXPERIMENTS, load_experiment

    tables = load_experiment("performance_tables")
    assert tables.main([str(EXPERIMENTS.parent / "docs" / "performance.md"), "--check"]) == 0, (
        "run python experiments/performance_tables.py"
    )


def test_table_cli_json_and_old_runs_skipped(tmp_path, capsys):
    from bevpr.reporting.table import main

    _run(tmp_path / "runs" / "s0", 0, np.arange(40) < 30)
    old = tmp_path / "runs" / "old"
    old.mkdir()
    (old / "test_queries.csv").write_text("query_id,session,frame_id,x,y,yaw,top1_correct\nq/1,query,1,0,0,0,1\n")
    assert main([str(tmp_path / "runs"), "--json", str(tmp_path / "t.json"), "--metrics", "R@1"]) == 0
    assert "75.0 (30/40) [" in capsys.readouterr().out
    assert read_results(tmp_path / "t.json")["rows"][0]["metrics"]["R@1"]["k"] == 30
    assert main([str(tmp_path / "nothing")]) == 2 and "no such run folder" in capsys.readouterr().err


def test_group_key_ignores_the_run_folder_repeated_in_the_resolved_config():
    """Resolved configs repeat the run folder (checkpoint dirpath, logger save_dir, trainer root): seeds run in
    their own folders must still group, while a real config difference must not."""
    from bevpr.reporting.runs import Run, group_key

    def cfg(seed, folder, encoder="deformable"):
        return {
            "seed": seed,
            "encoder": {"_target_": encoder},
            "paths": {"output_dir": folder},
            "callbacks": {"checkpoint": {"dirpath": f"{folder}/checkpoints"}},
            "logger": {"save_dir": folder},
            "trainer": {"default_root_dir": folder},
            "data": {"root": "/x", "note": "/runs/seed0-not-a-path-of-run-1"},
        }

    a = Run(Path("/runs/seed0"), cfg(0, "/runs/seed0"), 0, None)
    b = Run(Path("/runs/seed1"), cfg(1, "/runs/seed1"), 1, None)
    c = Run(Path("/runs/other"), cfg(0, "/runs/other", encoder="vanilla"), 0, None)
    assert group_key(a) == group_key(b)
    assert group_key(a) != group_key(c)
    # a string that merely starts like the folder's name (no separator) is kept as it is
    d = Run(Path("/runs/seed0"), {**cfg(0, "/runs/seed0"), "tag": "/runs/seed0x"}, 0, None)
    assert "/runs/seed0x" in group_key(d)


def test_find_runs_leaves_out_evaluations_nested_in_a_run(tmp_path):
    """A study keeps a checkpoint's extra evaluations in <run>/eval/<name>: tabling the arm folder must give the
    training runs only (mixing in the evaluations' other sessions made a garbage table); the evaluation folder
    named directly is tabled."""
    ok = np.ones(40, bool)
    for s in (0, 1):
        _run(tmp_path / "arm" / f"seed{s}", s, ok)
        _run(tmp_path / "arm" / f"seed{s}" / "eval" / "fault_d0", s, ~ok)
    assert [r.path.name for r in find_runs(tmp_path / "arm")] == ["seed0", "seed1"]
    assert [r.path.name for r in find_runs(tmp_path / "arm" / "seed0" / "eval")] == ["fault_d0"]
    assert [r.path.name for r in find_runs(tmp_path / "arm" / "seed1" / "eval" / "fault_d0")] == ["fault_d0"]


def test_runs_before_and_after_the_rig_augment_key_group_together(tmp_path):
    """datamodule.augment.rig was added later; off, it is the older runs' behaviour, so the seeds stay one row."""
    ok = np.ones(40, bool)
    old, new, on = (_run(tmp_path / n, s, ok) for n, s in (("old", 0), ("new", 1), ("on", 2)))
    for path, rig in ((old, None), (new, {"enabled": False, "zoom": [1.0, 1.0]}), (on, {"enabled": True})):
        cfg = yaml.safe_load((path / "config.yaml").read_text())
        cfg["datamodule"] = {"batch_size": 16, "augment": {"enabled": True, **({} if rig is None else {"rig": rig})}}
        (path / "config.yaml").write_text(yaml.safe_dump(cfg))
    runs = {r.path.name: r for r in find_runs(tmp_path)}
    assert group_key(runs["old"]) == group_key(runs["new"]) != group_key(runs["on"])


def test_runs_before_and_after_the_deformable_knobs_group_together(tmp_path):
    """encoder.query_sharing / offset_init were added later; at their defaults (cell / detr) the older runs'
    behaviour, so those seeds stay one row; another value is another model."""
    ok = np.ones(40, bool)
    names = (("old", 0), ("new", 1), ("radius", 2), ("centred", 3))
    paths = {n: _run(tmp_path / n, s, ok) for n, s in names}
    extra = {"old": {}, "new": {"query_sharing": "cell", "offset_init": "detr"}, "radius": {"query_sharing": "radius"}}
    extra["centred"] = {"query_sharing": "cell", "offset_init": "centred"}
    for n, path in paths.items():
        cfg = yaml.safe_load((path / "config.yaml").read_text())
        cfg["encoder"] = {"grid_size": 32, **extra[n]}
        (path / "config.yaml").write_text(yaml.safe_dump(cfg))
    runs = {r.path.name: r for r in find_runs(tmp_path)}
    keys = {n: group_key(r) for n, r in runs.items()}
    assert keys["old"] == keys["new"] and len({keys["old"], keys["radius"], keys["centred"]}) == 3


def test_git_commit_is_dirty_for_code_changes_not_for_results_files(tmp_path):
    """A benchmark rewriting its committed results file measures the commit's code: no ``+dirty``; a changed
    source file is dirty, also when asked from a subfolder (the scripts ask from the imported package's folder)."""

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)  # fmt: skip

    (tmp_path / "src" / "pkg").mkdir(parents=True)
    (tmp_path / "experiments" / "results").mkdir(parents=True)
    (tmp_path / "src" / "pkg" / "code.py").write_text("x = 1\n")
    (tmp_path / "experiments" / "results" / "bench.json").write_text("{}\n")
    git("init", "-q")
    git("add", "-A")
    git("commit", "-qm", "init")
    clean = git_commit(tmp_path)
    assert clean != "unknown" and not clean.endswith("+dirty")
    (tmp_path / "experiments" / "results" / "bench.json").write_text('{"wall_s": 1.0}\n')
    assert git_commit(tmp_path / "src" / "pkg") == clean
    (tmp_path / "src" / "pkg" / "code.py").write_text("x = 2\n")
    assert git_commit(tmp_path / "src" / "pkg") == clean + "+dirty"
