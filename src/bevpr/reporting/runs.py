"""Tested run folders: find them, read their per-query tables, align query sets, stack seeds."""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from bevpr.config_legacy import LEGACY_VALUES
from bevpr.reporting.run_files import QueryTable, read_query_table

log = logging.getLogger(__name__)
IGNORED_FOR_GROUPING = ("seed", "paths", "ckpt_path", "test_after_fit", "cpu_allocator")
# config blocks added after runs were made, whose disabled state is the behaviour of those older runs: a disabled
# block is left out of the grouping key, so a run made before the block existed groups with one made after
OFF_MEANS_ABSENT = (("datamodule", "augment", "rig"),)


@dataclass
class Run:
    """A tested run folder: its resolved ``config`` (``config.yaml``), ``seed`` and per-query table."""

    path: Path
    config: dict
    seed: int | None
    table: QueryTable

    @property
    def label(self) -> str:
        """``run_label.txt`` (benchmark suites), else the command-line overrides without the seed
        (``.hydra/overrides.yaml``), else the model's choices."""
        lf = self.path / "run_label.txt"
        if lf.is_file():
            return lf.read_text().strip()
        ov = self.path / ".hydra" / "overrides.yaml"
        if ov.is_file():
            items = [o for o in (yaml.safe_load(ov.read_text()) or []) if not str(o).lstrip("+").startswith("seed=")]
            items = [o for o in items if not any(str(o).startswith(k) for k in ("hydra.", "paths.", "ckpt_path"))]
            if items:
                return " ".join(items)
        c = self.config

        def short(k):
            return str((c.get(k) or {}).get("_target_", "none")).rsplit(".", 1)[-1]

        return (
            f"{short('encoder')} {(c.get('backbone') or {}).get('name', '?')} {short('aggregator')} {short('fusion')}"
        )


def find_runs(root: Path, stage: str = "test", skip_unreadable: bool = False) -> list[Run]:
    """Every run folder at or under ``root`` holding ``<stage>_queries.csv`` (sorted by path), leaving out
    run folders nested in another run folder below ``root`` (a study's evaluations of a training run).

    ``skip_unreadable``: leave out (with a warning) runs whose table cannot be read (e.g. written by an older
    bevpr without ``has_positive``) instead of raising."""
    root = Path(root)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such run folder")
    files = [root / f"{stage}_queries.csv"] if (root / f"{stage}_queries.csv").is_file() else []
    files = files or sorted(root.rglob(f"{stage}_queries.csv"))
    # a run's nested evaluations (a study's ``seedN/eval/<evaluation>``) are other query sets of the same
    # checkpoint, reported by the study: not runs of this table (name the evaluation folder to table it)
    folders = {f.parent for f in files}
    files = [f for f in files if not any(a in folders for a in f.parent.parents if a != root and root in a.parents)]
    if not files:
        raise FileNotFoundError(f"{root}: no {stage}_queries.csv at or under it (was the run tested?)")
    runs = []
    for f in files:
        # an evaluation folder keeps the checkpoint's (merged) train config beside its own
        cfg_path = next(
            (p for p in (f.parent / "checkpoint_config.yaml", f.parent / "config.yaml") if p.is_file()), None
        )
        cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path else {}
        seed = cfg.get("seed") if isinstance(cfg, dict) else None
        try:
            table = read_query_table(f)
        except ValueError as e:
            if not skip_unreadable:
                raise
            log.warning("skipped: %s", e)
            continue
        runs.append(Run(f.parent, cfg or {}, None if seed is None else int(seed), table))
    return runs


def _without_run_dir(node, run_dir: str):
    """``node`` with every string naming the run folder (or a path inside it) rewritten to ``<run>``: the
    resolved config repeats the folder in callbacks, logger and trainer, which must not split seed groups."""
    if isinstance(node, dict):
        return {k: _without_run_dir(v, run_dir) for k, v in node.items()}
    if isinstance(node, list):
        return [_without_run_dir(v, run_dir) for v in node]
    if isinstance(node, str) and run_dir and (node == run_dir or node.startswith(run_dir.rstrip("/") + "/")):
        return "<run>" + node[len(run_dir.rstrip("/")) :]
    return node


def group_key(run: Run) -> str:
    """Canonical config of a run without what only tells seeds / folders apart."""
    return json.dumps(canonical_config(run.config), sort_keys=True, default=str)


def canonical_config(config: dict) -> dict:
    """A resolved train config without what only tells runs of one recipe apart: the seed, places on disk (the
    run folder becomes ``<run>``), disabled blocks and options newer than some runs at their legacy value
    (:data:`bevpr.config_legacy.LEGACY_VALUES`). Two runs of one recipe have equal canonical configs; results
    grouping and the study recipe check (:mod:`bevpr.study.recipe`) both rest on it."""
    run_dir = str((config.get("paths") or {}).get("output_dir") or "")
    c = {k: v for k, v in config.items() if k not in IGNORED_FOR_GROUPING}
    c = _without_run_dir(c, run_dir)
    if isinstance(c.get("datamodule"), dict):
        c["datamodule"] = {k: v for k, v in c["datamodule"].items() if k not in ("seed", "data")}
    if isinstance(c.get("data"), dict):
        c["data"] = {k: v for k, v in c["data"].items() if k != "root"}
    for path in OFF_MEANS_ABSENT:  # a block that is there but disabled
        c = _drop_at(c, path, lambda v: isinstance(v, dict) and not v.get("enabled", False))
    for key, legacy in LEGACY_VALUES.items():  # options newer than some runs, at the value of those runs
        c = _drop_at(c, tuple(key.split(".")), lambda v, d=legacy: v == d)
    return c


def _drop_at(c: dict, path: tuple[str, ...], drop) -> dict:
    """``c`` without the entry at ``path`` when ``drop(entry)`` holds (copies along the path; a path that is not
    there leaves ``c`` as it is)."""
    head = c.get(path[0])
    if len(path) == 1:
        return {k: v for k, v in c.items() if k != path[0]} if path[0] in c and drop(head) else c
    if not isinstance(head, dict):
        return c
    return {**c, path[0]: _drop_at(head, path[1:], drop)}


class QuerySetMismatch(ValueError):
    """Two runs were evaluated on different queries: they cannot be compared query by query."""


def aligned_hits(runs: list[Run], session: str, n: int = 1, ref: Run | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(S, M) R@n hits of the runs on the evaluated queries of ``session``, in the reference run's query
    order, and their (M, 2) positions. Raises :class:`QuerySetMismatch` naming the runs when a run's
    evaluated query set differs from the reference's."""
    ref = ref or runs[0]
    ids, _ = ref.table.hits(session, n)
    ref_s = ref.table.sessions[session]
    xy = ref_s["xy"][ref_s["has_positive"]]
    order = {q: i for i, q in enumerate(ids)}
    out = np.zeros((len(runs), len(ids)), bool)
    for r, run in enumerate(runs):
        rid, h = run.table.hits(session, n)
        if len(rid) != len(ids) or set(rid) != set(order):
            only_ref, only_run = len(set(ids) - set(rid)), len(set(rid) - set(ids))
            raise QuerySetMismatch(
                f"session '{session}': {ref.path} and {run.path} were evaluated on different queries "
                f"({len(ids)} vs {len(rid)}; {only_ref} only in the first, {only_run} only in the second): "
                "compare runs on the same world, sessions, region and revisit radius"
            )
        out[r, [order[q] for q in rid]] = h
    return out, xy
