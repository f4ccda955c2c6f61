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

import dataclasses
import json
import logging
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import bevpr  # noqa: F401  (registers OmegaConf resolvers)
from bevpr.cli import hydra_entry, run_cli
from bevpr.data.format import atomic_write_bytes
from bevpr.evaluation.localization import errors, precision_recall, share_at_precision, success, summarize
from bevpr.geometry.transforms import wrap_angle as wrap_to_pi
from bevpr.inference.calibration import fit_translation_gain
from bevpr.inference.checkpoint import load_checkpoint, model_fingerprint, weights_hash
from bevpr.inference.confidence import ConfidenceModel
from bevpr.inference.confidence import calibrate as calibrate_confidence
from bevpr.inference.errors import CheckpointError, LocalizeError, MapMismatchError
from bevpr.inference.index import IndexSpec
from bevpr.inference.localizer import LocalizationResult, Localizer
from bevpr.inference.map import MAP_JSON, LocalizationMap
from bevpr.inference.pose import PoseConfig
from bevpr.inference.sequence import SequenceConfig, apply_choice, filter_sequence
from bevpr.reporting.localization import plot_trajectory, query_records, write_results_csv, write_results_json

log = logging.getLogger(__name__)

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


def pose_config(node) -> PoseConfig | None:
    """The ``pose`` group -> :class:`PoseConfig` (None when ``pose.enabled`` is false)."""
    if node is None or not node.get("enabled", False):
        return None
    fields = {f for f in PoseConfig.__dataclass_fields__}
    kw = {k: v for k, v in OmegaConf.to_container(node, resolve=True).items() if k in fields}
    if "translation_gain" in kw:
        kw["translation_gain"] = tuple(float(g) for g in kw["translation_gain"])
    return PoseConfig(**kw)


def sequence_config(node) -> SequenceConfig | None:
    if node is None or not node.get("enabled", False):
        return None
    fields = {f for f in SequenceConfig.__dataclass_fields__}
    return SequenceConfig(**{k: v for k, v in OmegaConf.to_container(node, resolve=True).items() if k in fields})


def _localize(loc: Localizer, root, session, region, cfg: DictConfig, seq: SequenceConfig | None):
    results, ds = loc.localize_session(
        root, session, region, top_k=cfg.top_k, batch_size=cfg.batch_size, num_workers=cfg.num_workers
    )
    if seq is not None:
        sess = ds.split.sessions[0]
        fuse = (loc.pose.fuse_radius_m, loc.pose.fuse_beta) if loc.pose is not None else None
        apply_choice(results, filter_sequence(results, sess.timestamps_us[ds.split.frame], seq), loc.map.yaws, fuse)
    pos_err, head_err = errors(results, ds.split.xy, ds.split.yaw)
    return results, ds, pos_err, head_err


def _apply_search_settings(m, index_cfg: dict, map_path) -> None:
    """A loaded map keeps the index it was built with; the ``index`` group's search-time settings apply to it."""
    kind = index_cfg.get("kind", "flat")
    if kind != m.index.spec.kind:
        log.warning(
            "map %s holds a %s index; index=%s applies to maps built from now on (map.rebuild=true rebuilds it)",
            map_path,
            m.index.spec.kind,
            kind,
        )
        return
    keys = ("rerank", "ef_search", "nprobe", "threads")
    m.index.configure(**{k: index_cfg[k] for k in keys if index_cfg.get(k) is not None})


def run_localization(cfg: DictConfig) -> dict:
    """The CLI's work, from a composed ``localize`` config; returns the summary. Every output file is
    written atomically after all the work is done (a failure leaves none half-written)."""
    pose = pose_config(cfg.get("pose"))
    seq = sequence_config(cfg.get("sequence"))
    rerank = bool(cfg.get("pose") is not None and cfg.pose.get("rerank", False))
    loc = Localizer.from_checkpoint(cfg.checkpoint, device=cfg.device, pose=pose, rerank=rerank)
    if seq is not None and loc.pose is None:
        raise LocalizeError(
            "sequence=hmm needs metric poses: a BEV model and pose=bev (got pose=none or a panorama model)"
        )
    data_node = cfg.get("data")
    data_override = OmegaConf.to_container(data_node, resolve=True) if OmegaConf.is_config(data_node) else {}
    map_root = _resolve_root(cfg.map.root, loc.cfg, data_override)
    query_root = _resolve_root(cfg.query.root, loc.cfg, data_override) if cfg.query.get("root") else map_root
    out_dir = Path(cfg.output_dir)
    map_path = cfg.map.get("path")
    index_cfg = OmegaConf.to_container(cfg.index, resolve=True) if cfg.get("index") is not None else {}
    try:
        index_spec = IndexSpec.from_config(index_cfg)
    except ValueError as e:
        raise LocalizeError(str(e)) from e
    reused = False
    if map_path and (Path(map_path) / MAP_JSON).is_file() and not cfg.map.get("rebuild", False):
        m = loc.load_map(map_path)
        if m.session != cfg.map.session or (m.region or None) != (cfg.map.region or None):
            raise LocalizeError(
                f"map {map_path} holds session '{m.session}' region '{m.region}', not map.session={cfg.map.session} "
                f"map.region={cfg.map.region}; set map.rebuild=true or another map.path"
            )
        reused = True
        _apply_search_settings(m, index_cfg, map_path)
    else:
        bev_dims = int(cfg.pose.get("bev_dims", 8)) if cfg.get("pose") is not None else 8
        stream = bool(cfg.map.get("stream", False))
        if stream and not map_path:
            raise LocalizeError("map.stream=true writes the map while it is built and needs map.path")
        loc.build_map(
            map_root,
            cfg.map.session,
            cfg.map.region,
            polar=cfg.map.polar,
            batch_size=cfg.batch_size,
            num_workers=cfg.num_workers,
            bev_dims=bev_dims,
            index=index_spec,
            path=map_path if stream else None,
        )
        reused = stream  # a streamed map is on disk already
    radius, max_head = float(cfg.success_radius), float(cfg.confidence.max_heading_deg)
    conf_model, calib = None, None
    if cfg.confidence.get("path"):
        conf_model = ConfidenceModel.load(cfg.confidence.path)
    elif cfg.confidence.get("calibrate_region"):
        cal_region = cfg.confidence.calibrate_region
        if cal_region == cfg.query.region:
            raise LocalizeError(
                f"confidence.calibrate_region={cal_region} is the query region: calibrate on another (val)"
            )
        c_res, c_ds, _, _ = _localize(loc, query_root, cfg.query.session, cal_region, cfg, seq)
        calib = {"region": cal_region}
        if loc.pose is not None and cfg.pose.get("calibrate_gain", False):
            gain = fit_translation_gain(c_res, c_ds.split.xy, loc.map.positions, loc.map.yaws, radius)
            loc.pose = dataclasses.replace(loc.pose, translation_gain=gain)
            calib["translation_gain"] = gain  # confidence features below were measured with gain (1, 1)
        conf_model = calibrate_confidence(c_res, c_ds.split.xy, c_ds.split.yaw, radius, max_head)
        calib.update(conf_model.meta or {})
    results, ds, pos_err, head_err = _localize(loc, query_root, cfg.query.session, cfg.query.region, cfg, seq)
    if conf_model is not None:
        for r, p in zip(results, conf_model.predict(results)):
            r.confidence = float(p)
    ok = success(pos_err, head_err, radius, max_head)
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
            "pose": None if loc.pose is None else vars(loc.pose),
            "rerank": loc.rerank,
            "sequence": None if seq is None else vars(seq),
            f"share_within_{radius:g}m_{max_head:g}deg": float(ok.mean()) if len(ok) else float("nan"),
            "median_timings_ms": {
                k: float(np.nanmedian([r.timings_ms.get(k, np.nan) for r in results]))
                for k in ("descriptor", "retrieval", "pose")
            },
        }
    )
    pr = None
    if conf_model is not None:
        conf = np.array([r.confidence for r in results])
        summary["confidence"] = {
            "calibration": calib or {"path": str(cfg.confidence.path)},
            "share_at_precision": share_at_precision(conf, ok, tuple(cfg.confidence.precision_levels)),
        }
        pr = precision_recall(conf, ok)
    # all the work is done: write the outputs (each atomically)
    out_dir.mkdir(parents=True, exist_ok=True)
    if map_path and not reused:
        loc.save_map(map_path)
    csv_path = write_results_csv(out_dir / "localize.csv", results, ds, pos_err, head_err, radius)
    summary["csv"] = str(csv_path)
    write_results_json(out_dir / "localize.json", query_records(results, ds, pos_err, head_err), summary)
    if conf_model is not None:
        conf_model.save(out_dir / "confidence.json")
        rows = ["threshold,precision,share_localized,accepted"]
        rows += [
            f"{t:.6f},{p:.6f},{r:.6f},{n}"
            for t, p, r, n in zip(*(pr[k] for k in ("threshold", "precision", "recall", "accepted")))
        ]
        atomic_write_bytes(out_dir / "precision_recall.csv", ("\n".join(rows) + "\n").encode())
    if cfg.get("plot", True):
        est = np.array([r.position for r in results], np.float64).reshape(-1, 2)
        title = f"{cfg.query.session}:{cfg.query.region or 'all'} in {cfg.map.session} ({len(loc.map)} frames)"
        plot_trajectory(out_dir / "trajectory.png", est, ds.split.xy, loc.map.positions, pos_err, title)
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


@hydra_entry("bevpr-localize", "localize")
def _hydra_main(cfg: DictConfig) -> None:
    torch.set_grad_enabled(False)
    run_localization(cfg)


def main() -> None:
    """Console entry ``bevpr-localize``: user errors print one message (bevpr.cli)."""
    run_cli("bevpr-localize", _hydra_main)


if __name__ == "__main__":
    main()
