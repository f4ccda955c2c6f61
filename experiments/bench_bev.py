"""Benchmark of the BEV encoders: per-stage latency and peak memory, vanilla vs deformable.

Stages (inference, ``torch.inference_mode``, batch of B places):
  image features  - the backbone over all B x V images,
  BEV             - the encoder: features -> Cartesian BEV (B, C, X, Y),
  aggregation     - ``cartesian_to_polar`` + DFT head (descriptor),
  total           - the whole chain measured end to end (not the sum of the stages).
Latency: median over ``--repeats`` runs after ``--warmup`` runs. Peak memory: the largest total of live
torch CPU tensor bytes during the stage above what was live before it, read from the PyTorch profiler's
allocation events (``profile_memory=True``; ``extra_fields.total_allocated``), measured in separate runs
so the profiler does not distort the timings. It counts every tensor the allocator hands out, including
intermediates inside ops, but not memory that libraries (oneDNN scratchpads, BLAS) allocate on their own.
Settings: ``nclt`` (the paper's: 5 cameras 224x384, ResNet-50 truncated after layer3 and fused with
layer2 at stride 8, 100x100 BEV over +-70 m, 20 heights / anchors, batch 1) and ``synthetic`` (the
defaults of conf/encoder/*.yaml on data=synthetic: 4 cameras 96x192, ResNet-18). ``train_batch`` also
times the deformable encoder on a 16-place synthetic training batch, with and without per-view
rebatching (the issue's naive measurement). ``map`` times map building with the default CPU model
(tiny backbone, batches of 32 places): places per second. Every stage is timed in each of
``--precisions`` (default fp32 and bf16-mixed, autocast as the model's ``precision`` does), all
interleaved in one process; the deformable/vanilla ratios and the peak memory use the precision that
``precision=auto`` picks on this machine. Ratios are computed from numbers of the same run; a GEMM speed
probe at the start and at the end (``bevpr.speed_probe``) records the CPU's state. The
whole training step per encoder is benchmarked by ``experiments/bench_train_step.py``.

Usage: python experiments/bench_bev.py [--quick] [--settings nclt synthetic map train_batch]
       [--precisions 32-true bf16-mixed] [--out FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from omegaconf import OmegaConf

from bevpr.data.files import atomic_write_text
from bevpr.geometry.polar import cartesian_to_polar
from bevpr.geometry.transforms import rot_z
from bevpr.models.aggregators import DFTHead
from bevpr.models.backbones import ImageBackbone
from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder
from bevpr.models.encoders.vanilla_bev import VanillaBEVEncoder
from bevpr.models.precision import autocast, cpu_bf16_path, cpu_model, resolve_precision
from bevpr.speed_probe import describe, speed_probe

ROOT = Path(__file__).resolve().parents[1]
R_FRONT = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # camera looking along body +x


def encoder_defaults(name: str) -> dict:
    cfg = OmegaConf.load(ROOT / "conf" / "encoder" / f"{name}.yaml")
    return {k: v for k, v in OmegaConf.to_container(cfg, resolve=False).items()
            if k not in ("_target_", "in_channels", "out_channels", "bev_range", "z_range")}  # fmt: skip


def data_geometry(name: str, fallback: dict) -> dict:
    path = ROOT / "conf" / "data" / f"{name}.yaml"
    if not path.is_file():
        return fallback
    cfg = OmegaConf.load(path)
    return {
        "bev_range": float(cfg.get("bev_range", fallback["bev_range"])),
        "z_range": [float(z) for z in cfg.get("z_range", fallback["z_range"])],
        "image_size": [int(s) for s in cfg.get("image_size", fallback["image_size"])],
    }


def make_batch(B: int, V: int, H: int, W: int, hfov_deg: float, cam_z: float = 1.5) -> dict:
    """A ring of V pinhole cameras evenly spaced in yaw (each sample yawed differently)."""
    f = (W / 2) / math.tan(math.radians(hfov_deg) / 2)
    K = torch.tensor([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])
    T = torch.empty(B, V, 4, 4)
    for b in range(B):
        for v in range(V):
            M = np.eye(4)
            M[:3, :3] = rot_z(2 * math.pi * v / V + 0.37 * b) @ R_FRONT
            M[:3, 3] = [0.0, 0.0, cam_z]
            T[b, v] = torch.from_numpy(M)
    g = torch.Generator().manual_seed(0)
    return {
        "images": torch.randn(B, V, 3, H, W, generator=g),
        "intrinsics": K.expand(B, V, 3, 3).clone(),
        "T_body_cam": T,
        "image_valid": torch.ones(B, V, dtype=torch.bool),
    }


def measure(fns: dict, warmup: int, repeats: int) -> dict:
    """Interleaved timing: every repeat runs each function once (rotating the order), so load from
    other processes on a shared machine hits all of them alike. Returns per name the median wall
    and process-CPU seconds and the wall runs."""
    names = list(fns)
    for _ in range(warmup):
        for n in names:
            fns[n]()
    wall = {n: [] for n in names}
    cpu = {n: [] for n in names}
    for r in range(repeats):
        for n in names[r % len(names) :] + names[: r % len(names)]:
            t0, c0 = time.perf_counter(), time.process_time()
            fns[n]()
            wall[n].append(time.perf_counter() - t0)
            cpu[n].append(time.process_time() - c0)
    return {n: {"wall_s": statistics.median(wall[n]), "cpu_s": statistics.median(cpu[n]), "runs_s": wall[n]}
            for n in names}  # fmt: skip


def peak_bytes(fn) -> int:
    """Peak of live torch CPU tensor bytes during fn() above those live before it (profiler allocation events)."""
    from torch._C._profiler import _EventType
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = []
    stack = list(prof.profiler.kineto_results.experimental_event_tree())
    while stack:
        e = stack.pop()
        stack.extend(e.children)
        if e.tag == _EventType.Allocation and str(e.extra_fields.device) == "cpu":
            events.append((e.start_time_ns, e.extra_fields.alloc_size, e.extra_fields.total_allocated))
    if not events:
        return 0
    events.sort()
    base = events[0][2] - events[0][1]
    return int(max(t for _, _, t in events) - base)


_LAST: dict = {}  # setting -> (deformable encoder, batch, features, pipeline) for profiling


class Pipeline:
    def __init__(self, backbone, encoder, head, num_rings=40, num_sectors=120):
        self.backbone, self.encoder, self.head = backbone.eval(), encoder.eval(), head.eval()
        self.R, self.S = num_rings, num_sectors

    def features(self, images):
        B, V = images.shape[:2]
        return self.backbone(images.flatten(0, 1)).unflatten(0, (B, V))

    def aggregate(self, bev):
        return self.head(cartesian_to_polar(bev, self.R, self.S))

    def total(self, batch):
        return self.aggregate(self.encoder(self.features(batch["images"]), batch))


PRECISIONS: list[str] = ["32-true", "bf16-mixed"]  # set by --precisions
DEFAULT_PRECISION = resolve_precision("auto", "cpu")[0]  # what precision=auto picks on this machine


def bench_setting(name, backbone, encoders: dict, batch, head_channels, warmup, repeats, memory=True) -> dict:
    """Per stage, encoder and precision (interleaved); ratios at the default precision and bf16/fp32."""
    out = {"encoders": {}, "default_precision": DEFAULT_PRECISION}
    head = DFTHead(head_channels, reduced_channels=1, crop=16)
    pipes = {n: Pipeline(backbone, e, head) for n, e in encoders.items()}
    first = next(iter(pipes))
    with torch.inference_mode():
        backbone.eval()
        fns, feats, bevs = {}, {}, {}
        for p in PRECISIONS:
            with autocast(p, "cpu"):
                feats[p] = pipes[first].features(batch["images"])
                for n, e in encoders.items():
                    bevs[n, p] = e(feats[p], batch)
            fns[f"features/{p}"] = lambda p=p: _amp(p, lambda: pipes[first].features(batch["images"]))
            for n, e in encoders.items():
                fns[f"bev/{n}/{p}"] = lambda e=e, p=p: _amp(p, lambda: e(feats[p], batch))
                fns[f"aggregation/{n}/{p}"] = lambda q=pipes[n], b=bevs[n, p], p=p: _amp(p, lambda: q.aggregate(b))
                fns[f"total/{n}/{p}"] = lambda q=pipes[n], p=p: _amp(p, lambda: q.total(batch))
        t = measure(fns, warmup, repeats)
        out["features_shape"] = list(feats[PRECISIONS[0]].shape)
        for n, e in encoders.items():
            for p in PRECISIONS:
                row = {
                    "image_features_s": t[f"features/{p}"]["wall_s"],
                    "bev_s": t[f"bev/{n}/{p}"]["wall_s"],
                    "aggregation_s": t[f"aggregation/{n}/{p}"]["wall_s"],
                    "total_s": t[f"total/{n}/{p}"]["wall_s"],
                    "cpu_s": {k: t[f"{k}/{n}/{p}"]["cpu_s"] for k in ("bev", "aggregation", "total")}
                    | {"image_features": t[f"features/{p}"]["cpu_s"]},
                    "bev_runs_s": t[f"bev/{n}/{p}"]["runs_s"],
                    "total_runs_s": t[f"total/{n}/{p}"]["runs_s"],
                    "places_per_s": batch["images"].shape[0] / t[f"total/{n}/{p}"]["wall_s"],
                }
                row["bev_share_of_total"] = row["bev_s"] / row["total_s"]
                if memory and p == DEFAULT_PRECISION:
                    row["bev_peak_bytes"] = peak_bytes(lambda e=e, p=p: _amp(p, lambda: e(feats[p], batch)))
                    row["total_peak_bytes"] = peak_bytes(lambda q=pipes[n], p=p: _amp(p, lambda: q.total(batch)))
                row["bev_shape"] = list(bevs[n, p].shape)
                row["parameters"] = sum(x.numel() for x in e.parameters())
                out["encoders"][f"{n}/{p}"] = row
                print(f"  [{name}] {n}/{p}: " + ", ".join(
                    f"{k}={v:.4f}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in row.items() if not k.endswith("runs_s") and k != "cpu_s"), flush=True)  # fmt: skip
        if "deformable" in encoders:
            _LAST[name] = (encoders["deformable"], batch, feats[DEFAULT_PRECISION], pipes["deformable"])
    encs = out["encoders"]
    ratios = {}
    dp = DEFAULT_PRECISION
    if f"vanilla/{dp}" in encs and f"deformable/{dp}" in encs:
        v, d = encs[f"vanilla/{dp}"], encs[f"deformable/{dp}"]
        ratios["deformable_over_vanilla_bev_time"] = d["bev_s"] / v["bev_s"]
        ratios["deformable_over_vanilla_bev_cpu_time"] = d["cpu_s"]["bev"] / v["cpu_s"]["bev"]
        if memory:
            ratios["deformable_over_vanilla_bev_peak_memory"] = d["bev_peak_bytes"] / v["bev_peak_bytes"]
    for n in encoders:
        a, b = encs.get(f"{n}/32-true"), encs.get(f"{n}/bf16-mixed")
        if a and b:
            for stage in ("image_features", "bev", "aggregation", "total"):
                ratios[f"{n}_bf16_over_fp32_{stage}_time"] = b[f"{stage}_s"] / a[f"{stage}_s"]
    out["ratios"] = ratios
    return out


def _amp(precision: str, fn):
    with autocast(precision, "cpu"):
        return fn()


def profile_stage(fn, path: Path, repeats: int = 2) -> str:
    """pyinstrument profile of ``fn`` (text written to ``path``); returns the path, or why not."""
    try:
        from pyinstrument import Profiler
    except ImportError:  # pragma: no cover - dev extra
        return "pyinstrument not installed (pip install -e '.[dev]')"
    prof = Profiler(interval=0.002)
    # the stored features are in the default precision's dtype: call the encoder as the model does
    amp = torch.autocast("cpu", dtype=torch.bfloat16, enabled=DEFAULT_PRECISION == "bf16-mixed")
    with torch.inference_mode(), amp:
        fn()
        prof.start()
        for _ in range(repeats):
            fn()
        prof.stop()
    atomic_write_text(path, prof.output_text(unicode=False, color=False))
    return str(path)


def setting_nclt(warmup, repeats, channels):
    geo = data_geometry("nclt", {"bev_range": 70.0, "z_range": [-2.0, 20.0], "image_size": [224, 384]})
    H, W = geo["image_size"]
    backbone = ImageBackbone("resnet50", out_stage=3, out_channels=channels, fuse_previous=True)
    common = dict(bev_range=geo["bev_range"], z_range=geo["z_range"], grid_size=100)
    vcfg = encoder_defaults("vanilla") | {"num_heights": 20}
    dcfg = encoder_defaults("deformable") | {"num_anchors": 20, "num_points": 1}
    encoders = {
        "vanilla": VanillaBEVEncoder(channels, channels, **(vcfg | common)),
        "deformable": DeformableBEVEncoder(channels, channels, **(dcfg | common)),
    }
    batch = make_batch(1, 5, H, W, hfov_deg=72.0 * 1.15, cam_z=1.23)
    info = {"cameras": 5, "image_hw": [H, W], "backbone": "resnet50 (layer3 fused with layer2, stride 8)",
            "channels": channels, "grid": 100, "heights_or_anchors": 20, **geo,
            "vanilla_cfg": vcfg | common, "deformable_cfg": dcfg | common}  # fmt: skip
    return info, bench_setting("nclt", backbone, encoders, batch, channels, warmup, repeats)


def setting_synthetic(warmup, repeats, channels, B=1):
    geo = data_geometry("synthetic", {"bev_range": 32.0, "z_range": [0.0, 8.0], "image_size": [96, 192]})
    H, W = geo["image_size"]
    backbone = ImageBackbone("resnet18", out_stage=3, out_channels=channels, fuse_previous=True)
    common = dict(bev_range=geo["bev_range"], z_range=geo["z_range"])
    vcfg, dcfg = encoder_defaults("vanilla"), encoder_defaults("deformable")
    encoders = {
        "vanilla": VanillaBEVEncoder(channels, channels, **(vcfg | common)),
        "deformable": DeformableBEVEncoder(channels, channels, **(dcfg | common)),
    }
    batch = make_batch(B, 4, H, W, hfov_deg=100.0, cam_z=1.6)  # the synthetic default rig
    info = {"cameras": 4, "image_hw": [H, W], "backbone": "resnet18 (layer3 fused with layer2, stride 8)",
            "channels": channels, "batch": B, **geo, "vanilla_cfg": vcfg | common,
            "deformable_cfg": dcfg | common}  # fmt: skip
    return info, bench_setting("synthetic", backbone, encoders, batch, channels, warmup, repeats)


def setting_map(warmup, repeats, channels, B=32):
    """Map building: the default CPU model (tiny backbone) on eval batches of B places; places/s."""
    geo = data_geometry("synthetic", {"bev_range": 32.0, "z_range": [0.0, 8.0], "image_size": [96, 192]})
    H, W = geo["image_size"]
    backbone = ImageBackbone("tiny", out_stage=3, out_channels=channels, fuse_previous=True)
    common = dict(bev_range=geo["bev_range"], z_range=geo["z_range"])
    vcfg, dcfg = encoder_defaults("vanilla"), encoder_defaults("deformable")
    encoders = {
        "vanilla": VanillaBEVEncoder(channels, channels, **(vcfg | common)),
        "deformable": DeformableBEVEncoder(channels, channels, **(dcfg | common)),
    }
    batch = make_batch(B, 4, H, W, hfov_deg=100.0, cam_z=1.6)
    info = {"cameras": 4, "image_hw": [H, W], "backbone": "tiny (the CPU default)", "channels": channels,
            "batch": B, **geo, "note": "model forward only (inference_mode); image decoding not included"}  # fmt: skip
    return info, bench_setting("map", backbone, encoders, batch, channels, warmup, repeats, memory=False)


def setting_train_batch(warmup, repeats, channels):
    """Forward + backward of the deformable encoder on a 16-place synthetic batch, rebatched vs naive."""
    geo = data_geometry("synthetic", {"bev_range": 32.0, "z_range": [0.0, 8.0], "image_size": [96, 192]})
    H, W = geo["image_size"]
    backbone = ImageBackbone("resnet18", out_stage=3, out_channels=channels, fuse_previous=True)
    batch = make_batch(16, 4, H, W, hfov_deg=100.0, cam_z=1.6)
    dcfg = encoder_defaults("deformable") | dict(bev_range=geo["bev_range"], z_range=geo["z_range"])
    with torch.no_grad():
        feats = backbone.eval()(batch["images"].flatten(0, 1)).unflatten(0, (16, 4))
    encs = {
        "rebatched": DeformableBEVEncoder(channels, channels, **(dcfg | {"rebatch": True})).train(),
        "naive_all_queries_all_views": DeformableBEVEncoder(channels, channels, **(dcfg | {"rebatch": False})).train(),
    }
    encs["naive_all_queries_all_views"].load_state_dict(encs["rebatched"].state_dict())

    def fwd(e):
        with torch.no_grad():
            e(feats, batch)

    def step(e):
        e(feats, batch).square().mean().backward()

    def trunk():
        with torch.no_grad():
            backbone(batch["images"].flatten(0, 1))

    fns = {"backbone": trunk}
    for n, e in encs.items():
        fns[f"forward/{n}"] = lambda e=e: fwd(e)
        fns[f"forward_backward/{n}"] = lambda e=e: step(e)
    t = measure(fns, warmup, repeats)
    res = {n: {"forward_s": t[f"forward/{n}"]["wall_s"], "forward_backward_s": t[f"forward_backward/{n}"]["wall_s"],
               "forward_cpu_s": t[f"forward/{n}"]["cpu_s"]} for n in encs}  # fmt: skip
    res["backbone_forward_s"] = t["backbone"]["wall_s"]
    for n in encs:
        print(f"  [train_batch] {n}: forward={res[n]['forward_s']:.3f}s "
              f"forward+backward={res[n]['forward_backward_s']:.3f}s", flush=True)  # fmt: skip
    print(f"  [train_batch] resnet18 trunk forward={res['backbone_forward_s']:.3f}s", flush=True)
    res["speedup_rebatched_vs_naive_forward"] = (
        res["naive_all_queries_all_views"]["forward_s"] / res["rebatched"]["forward_s"]
    )
    info = {"batch": 16, "cameras": 4, "image_hw": [H, W], "channels": channels, "deformable_cfg": dcfg}
    return info, res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="synthetic setting only, 1 warm-up, 3 repeats")
    p.add_argument("--settings", nargs="+", default=None, choices=["nclt", "synthetic", "map", "train_batch"])
    p.add_argument("--precisions", nargs="+", default=["32-true", "bf16-mixed"], help="each timed, interleaved")
    p.add_argument("--warmup", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--channels", type=int, default=128, help="backbone output = BEV channels")
    p.add_argument("--synthetic-channels", type=int, default=128, help="model.bev_channels of conf/train.yaml")
    p.add_argument("--no-profile", action="store_true", help="skip pyinstrument profiles of missed targets")
    p.add_argument("--out", type=Path, default=ROOT / "outputs" / "bench_bev.json")
    args = p.parse_args(argv)
    settings = args.settings or (["synthetic"] if args.quick else ["nclt", "synthetic", "map", "train_batch"])
    PRECISIONS[:] = args.precisions
    if DEFAULT_PRECISION not in PRECISIONS:
        PRECISIONS.append(DEFAULT_PRECISION)
    warmup = args.warmup if args.warmup is not None else 1
    repeats = args.repeats if args.repeats is not None else (3 if args.quick else 5)
    torch.manual_seed(0)
    from bench_train_step import git_commit

    report = {
        "command": " ".join(["python experiments/bench_bev.py", *(argv if argv is not None else sys.argv[1:])]),
        "commit": git_commit(),  # of the bevpr package imported (PYTHONPATH may point at another tree)
        "cpu": f"{cpu_model()} ({cpu_bf16_path()[1]})",
        "machine": {"platform": platform.platform(), "processor": platform.processor(),
                    "torch": torch.__version__, "threads": torch.get_num_threads(),
                    "load_average_start": list(os.getloadavg()), "speed_probe": {"start": speed_probe()},
                    "default_precision": DEFAULT_PRECISION, "why": resolve_precision("auto", "cpu")[1]},
        "method": {"latency": f"median of {repeats} interleaved runs after {warmup} warm-up, inference_mode; "
                              "wall clock (cpu_s: process CPU time)",
                   "memory": "peak live torch CPU tensor bytes above the stage's start (profiler allocation events)"},
        "settings": {},
    }  # fmt: skip
    for name in settings:
        print(f"setting {name} ...", flush=True)
        if name == "nclt":
            info, res = setting_nclt(warmup, repeats, args.channels)
        elif name == "synthetic":
            info, res = setting_synthetic(warmup, repeats, args.synthetic_channels)
        elif name == "map":
            info, res = setting_map(warmup, repeats, args.synthetic_channels)
        else:
            info, res = setting_train_batch(warmup, repeats, args.synthetic_channels)
        report["settings"][name] = {"config": info, "results": res}
        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(
            args.out, json.dumps(report, indent=2)
        )  # after every setting: a partial run keeps its results
    targets = {}
    for name, s in report["settings"].items():
        r = s["results"]
        if "deformable_over_vanilla_bev_peak_memory" in r.get("ratios", {}):
            d = r["encoders"][f"deformable/{DEFAULT_PRECISION}"]
            targets[name] = {
                "deformable_bev_time_le_0.5x_vanilla": r["ratios"]["deformable_over_vanilla_bev_time"] <= 0.5,
                "deformable_bev_peak_memory_le_0.25x_vanilla": r["ratios"].get(
                    "deformable_over_vanilla_bev_peak_memory", math.inf) <= 0.25,
                "deformable_bev_le_25pct_of_total": d["bev_share_of_total"] <= 0.25,
            }  # fmt: skip
    report["targets"] = targets
    report["machine"]["load_average_end"] = list(os.getloadavg())
    report["machine"]["speed_probe"]["end"] = speed_probe()
    report["profiles"] = {}
    if not args.no_profile:
        for name, t in targets.items():
            if all(t.values()):
                continue
            enc, batch, feats, pipe = _LAST[name]
            stem = args.out.with_suffix("")
            report["profiles"][name] = {
                "deformable_bev": profile_stage(
                    lambda e=enc, f=feats, b=batch: e(f, b), Path(f"{stem}_{name}_deformable_bev.txt")
                ),
                "deformable_total": profile_stage(
                    lambda p=pipe, b=batch: p.total(b), Path(f"{stem}_{name}_deformable_total.txt")
                ),
            }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(report, indent=2))
    print_table(report)
    print(f"wrote {args.out}")
    return 0


def print_table(report: dict) -> None:
    print(f"\nthreads={report['machine']['threads']}  torch={report['machine']['torch']}")
    print(f"load average {report['machine']['load_average_start']} -> {report['machine'].get('load_average_end')}")
    probe = report["machine"].get("speed_probe", {})
    if "end" in probe:
        print(f"GEMM speed probe: start {describe(probe['start'])}; end {describe(probe['end'])}")
    hdr = f"{'setting':<10} {'encoder':<22} {'features ms':>11} {'BEV ms':>9} {'aggr ms':>8} {'total ms':>9} "
    print(hdr + f"{'BEV %':>6} {'BEV peak MB':>11} {'total peak MB':>13}")
    for name, s in report["settings"].items():
        for enc, r in s["results"].get("encoders", {}).items():
            print(f"{name:<10} {enc:<22} {1e3 * r['image_features_s']:>11.1f} {1e3 * r['bev_s']:>9.1f} "
                  f"{1e3 * r['aggregation_s']:>8.2f} {1e3 * r['total_s']:>9.1f} {100 * r['bev_share_of_total']:>5.0f}% "
                  f"{r.get('bev_peak_bytes', 0) / 2**20:>11.1f} {r.get('total_peak_bytes', 0) / 2**20:>13.1f}")  # fmt: skip
        if "ratios" in s["results"]:
            print(f"{name:<10} ratios: " + ", ".join(f"{k}={v:.3f}" for k, v in s["results"]["ratios"].items()))
    for name, t in report.get("targets", {}).items():
        print(f"{name:<10} targets: " + ", ".join(f"{k}={'met' if v else 'MISSED'}" for k, v in t.items()))


if __name__ == "__main__":
    sys.exit(main())
