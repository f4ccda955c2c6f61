"""``python -m bevpr.benchmark ckpt_path=<ckpt>``: evaluate a checkpoint, without retraining, on

1. every held-out query session of its own world (test region; ``sessions=null``: all sessions but the
   test database, the main ``query`` first),
2. held-out towns: the same world generator with another ``data.seed`` (``towns``),
3. another rig preset in the first held-out town (``rigs``, e.g. ``nclt_like``),

and print one table (recall with k/n and the 95% place-level bootstrap interval per suite and session).
Writes ``benchmark.json`` (bevpr results schema, :mod:`bevpr.reporting.results`), ``benchmark.md`` and
each suite's ``test_metrics.json`` / ``test_summary.json`` / ``test_queries.csv`` under
``<output_dir>/<suite>/``. ``data.*`` / ``datamodule.*`` overrides apply to every suite, as in
``bevpr.evaluate``. Towns and rigs need the synthetic world (skipped with a warning otherwise).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.cli import hydra_entry, run_cli
from bevpr.errors import ConfigError
from bevpr.evaluate import (
    _COMMAND,
    build_datamodule,
    evaluation_trainer,
    load_module,
    merge_into_checkpoint_config,
    plain_overrides_to_forced,
    typed_command,
    user_added_keys,
)

log = logging.getLogger(__name__)


def heldout_sessions(data: DictConfig) -> list[str]:
    """Every query session of the data config's world but the test database; ``data.test.queries`` first."""
    from bevpr.data.datamodule import eval_spec, known_sessions

    db, queries = eval_spec(data, "test")
    known = known_sessions(OmegaConf.to_container(data, resolve=True))
    return list(dict.fromkeys([*queries, *(s for s in known if s != db)]))


def benchmark_suites(cfg: DictConfig, data: DictConfig) -> list[dict]:
    """``[{"name", "overrides": {dotted key: value}, "sessions": [...]}]`` in evaluation order."""
    sessions = list(cfg.sessions) if cfg.get("sessions") else heldout_sessions(data)
    suites = [{"name": "world", "overrides": {}, "sessions": sessions}]
    if data.get("name") != "synthetic":
        if cfg.get("towns") or cfg.get("rigs"):
            log.warning("benchmark: held-out towns and rigs need data=synthetic; evaluating the sessions only")
        return suites
    town_sessions = list(cfg.get("town_sessions") or ["query"])
    towns = [int(s) for s in (cfg.get("towns") or [])]
    for seed in towns:
        if seed == int(data.seed):
            raise ConfigError(f"benchmark.towns: {seed} is the checkpoint's own town (data.seed={data.seed})")
        suites.append({"name": f"town{seed}", "overrides": {"data.seed": seed}, "sessions": town_sessions})
    for rig in cfg.get("rigs") or []:
        if not towns:
            raise ConfigError("benchmark.rigs: give at least one held-out town (towns=[...]) to place the rig in")
        over = {"data.seed": towns[0], "data.rig": rig}
        suites.append({"name": f"town{towns[0]}-{rig}", "overrides": over, "sessions": town_sessions})
    return suites


def run_benchmark(cfg: DictConfig) -> dict:
    from bevpr.evaluation.rig_check import check_rig_usable
    from bevpr.reporting.results import markdown_table, results_doc, summary_rows, write_results
    from bevpr.reporting.run_files import atomic_write_text, session_summary, write_stage_files

    module, train_cfg = load_module(cfg.ckpt_path)
    base = merge_into_checkpoint_config(OmegaConf.create(train_cfg), cfg, user_added_keys())
    out_dir = Path(cfg.paths.output_dir)
    atomic_write_text(out_dir / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))
    rows: list[dict] = []
    for suite in benchmark_suites(cfg, base.data):
        merged = OmegaConf.create(OmegaConf.to_container(base, resolve=False))
        for key, value in suite["overrides"].items():
            OmegaConf.update(merged, key, value, merge=False)
        merged.data.test.queries = list(suite["sessions"])
        log.info("benchmark suite %s: %s, sessions %s", suite["name"], suite["overrides"], suite["sessions"])
        dm = build_datamodule(module, merged)
        dm.setup("test")
        key = "data.rig" if "data.rig" in suite["overrides"] else "data.rig (the checkpoint's)"
        check_rig_usable(dm.test_set.split.sessions, float(merged.data.bev_range), list(merged.data.z_range), key)
        trainer, callbacks = evaluation_trainer(cfg)
        trainer.test(module, datamodule=dm, verbose=False)
        evals = next(cb.evaluations["test"] for cb in callbacks if hasattr(cb, "evaluations"))
        suite_dir = out_dir / suite["name"]
        write_stage_files(suite_dir, "test", evals)
        # the suite's merged config and label: bevpr.reporting.table then groups the benchmarks of several
        # seeds per suite (mean +- std), bevpr.compare pairs them by seed
        atomic_write_text(suite_dir / "checkpoint_config.yaml", OmegaConf.to_yaml(merged, resolve=True))
        over = " ".join(f"{k}={v}" for k, v in suite["overrides"].items()) or "-"
        atomic_write_text(
            suite_dir / "run_label.txt", f"{suite['name']} ({over})\n" if suite["overrides"] else "world\n"
        )
        rows += summary_rows(suite["name"], {s: session_summary(ev) for s, ev in evals.items()}, {"overrides": over})
    doc = results_doc(
        f"Benchmark of {cfg.ckpt_path}",
        rows,
        note="test region; held-out sessions, towns (data.seed) and rigs; no retraining",
        command=typed_command("bevpr.benchmark"),
    )
    write_results(out_dir / "benchmark.json", doc)
    table = markdown_table(doc, columns=list(cfg.metrics))
    atomic_write_text(out_dir / "benchmark.md", table + "\n")
    print(table)
    return doc


@hydra_entry("bevpr-benchmark", "benchmark")
def _hydra_main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_benchmark(cfg)


def main() -> None:
    _COMMAND["line"] = " ".join(["python -m bevpr.benchmark", *sys.argv[1:]])
    sys.argv = [sys.argv[0], *plain_overrides_to_forced(sys.argv[1:])]
    run_cli("bevpr-benchmark", _hydra_main)


if __name__ == "__main__":
    main()
