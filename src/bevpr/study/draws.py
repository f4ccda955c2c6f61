"""What a study's evaluations render: the synthetic (session, test-region) units of its fault draws.

An evaluation (``bevpr.evaluate``) merges its ``data.*`` overrides into its checkpoint's data config
and renders, on first use, every query session it names in the test region (the database's test region
is already there from the training's own test). The units are keyed by the session's full spec (cache:
:mod:`bevpr.data.synthetic.cache`), so a draw whose spec equals a session the benchmark world already
rendered (``faults.seed = 0`` of ``rot2deg``, ...) costs nothing, and an arm's evaluations after the
first reuse the renders of the first. :func:`render_plan` lists the units, their frames and whether
they are cached; the dry run prints it with the CPU estimate at :data:`RENDER_CPU_S_PER_FRAME`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import yaml
from omegaconf import DictConfig, OmegaConf

from bevpr.study.spec import CONF_DIR, RunItem

# CPU-seconds per rendered frame (4 cameras 96x192 + a 32-beam scan) of the benchmark world's query-like
# sessions: 389.4 CPU-s for 4801 frames (the benchmark's held-out sessions, load 2.8, 2 workers, 04:11 on
# 2026-12-15) = 0.081; experiments/studies/fault_draw_cost.py measures it again on a handful of frames.
RENDER_CPU_S_PER_FRAME = 0.081


@dataclass(frozen=True)
class RenderUnit:
    session: str
    region: str
    key: str  # the session key (cache folder <session>-<key>)
    frames: int
    cached: bool
    path: Path


@lru_cache(maxsize=32)
def train_data_config(train_overrides: tuple[str, ...]) -> dict:
    """The ``data`` config a training with these overrides records in its checkpoint (plain dict)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    if GlobalHydra.instance().is_initialized():
        GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        cfg = compose("train", overrides=list(train_overrides))
    return OmegaConf.to_container(cfg.data, resolve=True)


def evaluation_data_config(item: RunItem) -> DictConfig:
    """The data config ``bevpr.evaluate`` builds for an evaluation run: its training's data config with
    the evaluation's ``data.*`` overrides merged in (lists replaced), as :mod:`bevpr.evaluate` does."""
    if item.kind != "evaluate" or item.parent is None:
        raise ValueError(f"{item.label}: not an evaluation of a training")
    train = tuple(o for o in item.parent.overrides if not o.startswith("seed="))
    data = OmegaConf.create(train_data_config(train))
    for o in item.overrides:
        key, _, value = o.lstrip("+").partition("=")
        if not key.startswith("data."):
            continue
        OmegaConf.update(data, key.removeprefix("data."), yaml.safe_load(value), merge=True, force_add=True)
    return data


def test_frames(cfg: dict, town, name: str) -> int:
    """Frames of session ``name`` in the test region (its trajectory only: nothing is rendered)."""
    import numpy as np

    from bevpr.data.synthetic.sessions import name_seed, plan_trajectory

    spec = cfg["world"]["sessions"][name]
    rng = np.random.default_rng([cfg["seed"], name_seed(str(spec.get("random_stream") or name)), 1])
    traj = plan_trajectory(town, spec, cfg["world"], rng)
    return int((town.region_of_s(traj.s) == "test").sum())


def render_plan(items: Sequence[RunItem]) -> list[RenderUnit]:
    """Every (session, test region) unit the study's evaluations read (database and queries), once each."""
    from bevpr.data.synthetic.cache import session_key, synthetic_config, unit_dir, world_dir
    from bevpr.data.synthetic.store import COMPLETE
    from bevpr.data.synthetic.world import build_town

    out: dict[Path, RenderUnit] = {}
    towns: dict[str, object] = {}
    for it in items:
        if it.kind != "evaluate":
            continue
        data = evaluation_data_config(it)
        if data.get("name") != "synthetic":
            continue
        cfg = synthetic_config(data)
        world = world_dir(data, cfg)
        names = [data.test.database, *OmegaConf.to_container(data.test.queries)]  # another town / rig: its db too
        for name in names:
            path = unit_dir(world, cfg, str(name), "test")
            if path in out:
                continue
            if str(world) not in towns:
                towns[str(world)] = build_town(cfg["world"], cfg["seed"])
            frames = test_frames(cfg, towns[str(world)], str(name))
            out[path] = RenderUnit(
                str(name), "test", session_key(cfg, str(name)), frames, (path / COMPLETE).is_file(), path
            )
    return list(out.values())


def plan_lines(units: Sequence[RenderUnit], cpu_s_per_frame: float = RENDER_CPU_S_PER_FRAME) -> list[str]:
    """Dry-run summary of :func:`render_plan`: cached / to-render units and frames, and the CPU estimate."""
    todo = [u for u in units if not u.cached]
    frames = sum(u.frames for u in todo)
    lines = [
        f"renders (test region): {len(units)} session units, {len(units) - len(todo)} cached, {len(todo)} to render "
        f"= {frames} frames, about {frames * cpu_s_per_frame / 60:.0f} CPU-min at {cpu_s_per_frame} CPU-s/frame "
        "(paid by the first evaluation that reads each unit)"
    ]
    lines += [f"  {'cached ' if u.cached else 'render '} {u.frames:5d} frames  {u.path}" for u in units]
    return lines
