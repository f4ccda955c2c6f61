"""``python -m bevpr.localize`` (``bevpr-localize``): localize a query session in a map built with a trained model.

CLI (Hydra, ``conf/localize.yaml``)::

    python -m bevpr.localize checkpoint=PATH map.root=DATASET map.session=db query.session=query \
        [map.region=test] [query.region=test] [map.path=maps/db_test] [top_k=5]

writes ``localize.csv`` (one row per query: top-k database frame ids and descriptor distances, the
estimated position and heading, and, where the query has a ground-truth pose, the position and heading
errors) and ``localize_summary.json`` into the run folder, and prints the median position / heading
errors and the share of queries within ``success_radius`` (2 m).

The work is done by :mod:`bevpr.inference` (checkpoint loading, maps, the :class:`Localizer` Python
API); its names are re-exported here for compatibility.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.data.format import atomic_write_bytes
from bevpr.evaluation.localization import errors, summarize
from bevpr.geometry.transforms import wrap_angle as wrap_to_pi
from bevpr.inference.checkpoint import load_checkpoint, model_fingerprint, weights_hash
from bevpr.inference.errors import CheckpointError, LocalizeError, MapMismatchError
from bevpr.inference.localizer import LocalizationResult, Localizer
from bevpr.inference.map import MAP_JSON, LocalizationMap
from bevpr.reporting.localization import write_results_csv

__all__ = [
    "CheckpointError",
    "LocalizationMap",
    "LocalizationResult",
    "LocalizeError",
    "Localizer",
    "MapMismatchError",
    "errors",
    "load_checkpoint",
    "main",
    "model_fingerprint",
    "run_localization",
    "summarize",
    "weights_hash",
    "wrap_to_pi",
    "write_results_csv",
]


def _resolve_root(root, cfg: dict, data_override: Mapping | None) -> Path:
    if root not in (None, "", "null"):
        return Path(str(root))
    from bevpr.data.datamodule import resolve_dataset_root

    data = OmegaConf.merge(OmegaConf.create(cfg.get("data") or {}), OmegaConf.create(dict(data_override or {})))
    return resolve_dataset_root(OmegaConf.to_container(data, resolve=True))


def run_localization(cfg: DictConfig) -> dict:
    """The CLI's work, from a composed ``localize`` config; returns the summary."""
    loc = Localizer.from_checkpoint(cfg.checkpoint, device=cfg.device)
    data_node = cfg.get("data")
    data_override = OmegaConf.to_container(data_node, resolve=True) if OmegaConf.is_config(data_node) else {}
    map_root = _resolve_root(cfg.map.root, loc.cfg, data_override)
    query_root = _resolve_root(cfg.query.root, loc.cfg, data_override) if cfg.query.get("root") else map_root
    out_dir = Path(cfg.output_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    map_path = cfg.map.get("path")
    reused = False
    if map_path and (Path(map_path) / MAP_JSON).is_file() and not cfg.map.get("rebuild", False):
        m = loc.load_map(map_path)
        if m.session != cfg.map.session or (m.region or None) != (cfg.map.region or None):
            raise LocalizeError(
                f"map {map_path} holds session '{m.session}' region '{m.region}', not map.session={cfg.map.session} "
                f"map.region={cfg.map.region}; set map.rebuild=true or another map.path"
            )
        reused = True
    else:
        loc.build_map(
            map_root,
            cfg.map.session,
            cfg.map.region,
            polar=cfg.map.polar,
            batch_size=cfg.batch_size,
            num_workers=cfg.num_workers,
        )
        if map_path:
            loc.save_map(map_path)
    results, ds = loc.localize_session(
        query_root,
        cfg.query.session,
        cfg.query.region,
        top_k=cfg.top_k,
        batch_size=cfg.batch_size,
        num_workers=cfg.num_workers,
    )
    pos_err, head_err = errors(results, ds.split.xy, ds.split.yaw)
    radius = float(cfg.success_radius)
    csv_path = write_results_csv(out_dir / "localize.csv", results, ds, pos_err, head_err, radius)
    summary = summarize(pos_err, head_err, radius)
    summary.update(
        {
            "checkpoint": loc.checkpoint_path,
            "map_session": cfg.map.session,
            "map_region": cfg.map.region,
            "map_frames": len(loc.map),
            "map_reused": reused,
            "query_session": cfg.query.session,
            "query_region": cfg.query.region,
            "csv": str(csv_path),
        }
    )
    atomic_write_bytes(out_dir / "localize_summary.json", json.dumps(summary, indent=1).encode())
    w = f"{radius:g}m"
    print(
        f"localized {summary['queries']} queries of {cfg.query.session} in a map of {len(loc.map)} frames of "
        f"{cfg.map.session}: median position error {summary['median_position_error_m']:.2f} m, "
        f"within {w}: {100 * summary[f'share_within_{w}']:.1f}%, median heading error "
        f"{summary['median_heading_error_deg']:.2f} deg (within {w}: "
        f"{summary[f'median_heading_error_deg_within_{w}']:.2f} deg); per-query results in {csv_path}"
    )
    return summary


@hydra.main(version_base="1.3", config_path="../../conf", config_name="localize")
def main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_localization(cfg)


if __name__ == "__main__":
    main()
