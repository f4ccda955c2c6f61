"""Scale benchmark of the map index (retrieval only): 10^6 places = a real map + distractors.

    # 1. descriptors (torch; the trained model): real map and query frames, another town, distractors
    python experiments/bench_scale.py prepare --checkpoint RUN_OR_CKPT --out /tmp/bench_scale [--places 1000000]
    # 2. per index: build, then in a fresh process load and query (numpy + FAISS only, no torch)
    python experiments/bench_scale.py run --data /tmp/bench_scale [--results experiments/results/bench_scale]

The places (rows of ``places.f32``, N x 256 float32, written in chunks to a memmap) are, in order:
1. the real map: every frame of the ``db`` session, embedded by the model;
2. another town: every frame of a second synthetic world (``data.seed`` + 1, ``world.size=tiny``), embedded;
3. distractors, made in the model's own descriptor space: the channel-reduced polar BEV (the DFT head's
   circular conv, what the descriptor is computed from) of a random real-map or other-town frame is
   perturbed and passed through the model's DFT aggregator, so every distractor is a genuine DFT
   descriptor of a real-valued polar BEV. Perturbations: per-cell Gaussian noise (sigma 0.1..0.6 of the
   BEV's std), per-ring gains (1 +- 0.2), and for half of them a blend with a second frame (weight
   0.5..0.9 on the first). A quarter start from real-map frames: near-duplicates of true matches, the
   hard ones; the rest from the other town.
Queries are every frame of the ``query`` session (another season and time of day; 35% driven the other
way). Exact search over all N places (``flat``) is the reference: "agreement" is how often an index's
top-1 is the exact top-1, and R@1 counts a top-1 that is a real map frame within ``radius`` metres.

Each index is built in its own process (``nice -n 5``; the builds run side by side) and queried in a
fresh one (so resident memory is the index's), one index at a time, with FAISS on ``--threads`` threads
and ``OMP_WAIT_POLICY=PASSIVE`` (the machine is shared). Reported per setting: single-query
latency (median / p90 wall, mean CPU), batched latency (batches of 200), RSS (VmRSS, split into
anonymous and file-backed pages), peak RSS, build time, agreement and R@1 with 95% Wilson intervals,
and the load average before and after.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

CHUNK = 8192


# ----------------------------------------------------------------------------------------------- prepare
def _embed(loc, root, session):
    """Descriptors (N, D), reduced polar BEVs (N, c, R, S) float32, xy (N, 2), regions (N,) of a session."""
    import torch

    ds = loc.dataset(root, session, None)
    descs, reduced = [], []
    for batch in loc._loader(ds, 16, 0):
        out = loc.embed(batch)
        descs.append(out["descriptor"].numpy())
        with torch.inference_mode():
            reduced.append(loc.model.aggregator.reduce(out["polar_bev"].float()).numpy())
    sess = ds.split.sessions[0]
    return np.concatenate(descs), np.concatenate(reduced), ds.split.xy.copy(), sess.regions[ds.split.frame]


def prepare(args) -> None:
    import torch
    from omegaconf import OmegaConf

    from bevpr.data.datamodule import resolve_dataset_root
    from bevpr.inference import Localizer
    from bevpr.inference.packing import packing_for_model

    torch.set_grad_enabled(False)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    loc = Localizer.from_checkpoint(args.checkpoint)
    if packing_for_model(loc.model) is None:
        raise SystemExit(
            f"{args.checkpoint}: the benchmark makes DFT distractors and needs a model with aggregator=dft"
        )
    data = OmegaConf.create(loc.cfg["data"])
    root = resolve_dataset_root(OmegaConf.to_container(data, resolve=True))
    other = OmegaConf.merge(data, {"seed": int(data.get("seed", 0)) + 1, "world": {"size": "tiny"}})
    t_other = time.time()
    other_root = resolve_dataset_root(OmegaConf.to_container(other, resolve=True))
    t_other = time.time() - t_other
    db_d, db_r, db_xy, db_reg = _embed(loc, root, "db")
    q_d, _, q_xy, q_reg = _embed(loc, root, "query")
    ot = [_embed(loc, other_root, s) for s in ("db", "query")]
    ot_d, ot_r = np.concatenate([o[0] for o in ot]), np.concatenate([o[1] for o in ot])
    dft = loc.model.aggregator.dft
    err = np.abs(dft(torch.from_numpy(db_r[:64])).numpy() - db_d[:64]).max()
    assert err < 1e-4, f"the distractor path differs from the model's descriptor by {err}"
    t_embed = time.time() - t0

    n_real, n_other = len(db_d), len(ot_d)
    n = max(int(args.places), n_real + n_other)
    places = np.lib.format.open_memmap(out / "places.npy", "w+", np.float32, (n, db_d.shape[1]))
    places[:n_real], places[n_real : n_real + n_other] = db_d, ot_d
    source = np.zeros(n, np.int8)  # 0 real map, 1 other town, 2 distractor of a real frame, 3 of an other-town one
    source[n_real : n_real + n_other] = 1
    pool = torch.from_numpy(np.concatenate([db_r, ot_r]))
    std = float(pool.std())
    g = torch.Generator().manual_seed(args.seed)
    t1 = time.time()
    for s in range(n_real + n_other, n, CHUNK):
        b = min(CHUNK, n - s)
        from_real = torch.rand(b, generator=g) < 0.25
        first = torch.where(
            from_real,
            torch.randint(0, n_real, (b,), generator=g),
            n_real + torch.randint(0, n_other, (b,), generator=g),
        )
        x = pool[first]
        blend = torch.rand(b, generator=g) < 0.5
        w = torch.where(blend, 0.5 + 0.4 * torch.rand(b, generator=g), torch.ones(b))[:, None, None, None]
        x = w * x + (1 - w) * pool[torch.randint(0, len(pool), (b,), generator=g)]
        x = x * (1 + 0.2 * torch.randn(b, 1, x.shape[2], 1, generator=g))
        x = x + (0.1 + 0.5 * torch.rand(b, 1, 1, 1, generator=g)) * std * torch.randn(x.shape, generator=g)
        places[s : s + b] = dft(x).numpy()
        source[s : s + b] = np.where(from_real.numpy(), 2, 3)
    places.flush()
    np.savez(
        out / "meta.npz", source=source, db_xy=db_xy, db_regions=db_reg, queries=q_d, query_xy=q_xy, query_regions=q_reg
    )
    ck = torch.load(loc.checkpoint_path, map_location="cpu", weights_only=False)
    info = {
        "checkpoint": str(loc.checkpoint_path),
        "checkpoint_epoch": ck.get("epoch"),
        "checkpoint_global_step": ck.get("global_step"),
        "dataset_root": str(root),
        "other_town_root": str(other_root),
        "places": n,
        "real_map_frames": n_real,
        "other_town_frames": n_other,
        "queries": len(q_d),
        "descriptor_dim": int(db_d.shape[1]),
        "other_town_render_s": round(t_other, 1),
        "embed_s": round(t_embed, 1),
        "distractors_s": round(time.time() - t1, 1),
        "seed": args.seed,
    }
    (out / "info.json").write_text(json.dumps(info, indent=1))
    print(json.dumps(info, indent=1))


# ----------------------------------------------------------------------------------------------- workers
def _mem() -> dict:
    """VmRSS / RssAnon / RssFile / VmHWM of this process, MB."""
    st = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        k, _, v = line.partition(":")
        if k in ("VmRSS", "RssAnon", "RssFile", "VmHWM"):
            st[k] = round(int(v.split()[0]) / 1024, 1)
    return st


def worker_build(args) -> None:
    import faiss

    from bevpr.inference.index import IndexSpec, MapIndex, drop_resident_pages
    from bevpr.inference.packing import DFTPacking

    faiss.omp_set_num_threads(args.threads)
    cfg = json.loads(args.config)
    places = np.load(Path(args.data) / "places.npy", mmap_mode="r")
    packing = DFTPacking(**cfg["packing"]) if cfg.get("packing") else None

    def chunks():
        for s in range(0, len(places), 65536):
            yield np.asarray(places[s : s + 65536])
            drop_resident_pages(places)

    t, c = time.perf_counter(), time.process_time()
    MapIndex.build(args.index, chunks(), IndexSpec(**cfg["spec"]), packing=packing, progress=False)
    res = {"build_s": time.perf_counter() - t, "build_cpu_s": time.process_time() - c, "build_mem_mb": _mem()}
    Path(args.report).write_text(json.dumps(res))


def worker_query(args) -> None:
    import faiss

    from bevpr.inference.index import MapIndex

    faiss.omp_set_num_threads(args.threads)
    base = _mem()
    meta = np.load(Path(args.data) / "meta.npz")
    q = np.ascontiguousarray(meta["queries"])
    idx = MapIndex.load(args.index)
    loaded = _mem()
    k = 5
    rows = []
    for setting in json.loads(args.sweep):
        idx.configure(**setting)
        idx.search(q[:20], k)  # warm-up
        n_single = min(len(q), args.single)
        wall = np.empty(n_single)
        c = time.process_time()
        for i in range(n_single):
            t = time.perf_counter()
            idx.search(q[i : i + 1], k)
            wall[i] = time.perf_counter() - t
        cpu_single = (time.process_time() - c) / n_single
        t, c = time.perf_counter(), time.process_time()
        found = [idx.search(q[s : s + 200], k) for s in range(0, len(q), 200)]
        batched = (time.perf_counter() - t) / len(q)
        batched_cpu = (time.process_time() - c) / len(q)
        dist, ids = np.concatenate([f[0] for f in found]), np.concatenate([f[1] for f in found])
        tag = "_".join(f"{a}{b}" for a, b in setting.items()) or "default"
        np.save(Path(args.out_prefix + f"_{tag}_ids.npy"), ids)
        np.save(Path(args.out_prefix + f"_{tag}_dist.npy"), dist)
        rows.append(
            {
                "setting": setting,
                "tag": tag,
                "single_ms_median": 1e3 * float(np.median(wall)),
                "single_ms_p90": 1e3 * float(np.percentile(wall, 90)),
                "single_cpu_ms_mean": 1e3 * cpu_single,
                "single_queries": n_single,
                "batched_ms_per_query": 1e3 * batched,
                "batched_cpu_ms_per_query": 1e3 * batched_cpu,
                "mem_after_mb": _mem(),
            }
        )
    res = {"mem_base_mb": base, "mem_loaded_mb": loaded, "index_meta": idx.meta, "settings": rows}
    Path(args.report).write_text(json.dumps(res))


# ----------------------------------------------------------------------------------------------- run
PACKING = {"rings": 40, "sectors": 120, "crop": 16, "channels": 1}
INDEXES = {
    "flat": {"spec": {"kind": "flat"}, "sweep": [{}], "single": 40},
    "ivf_pq": {
        "spec": {"kind": "ivf_pq", "nlist": 2048, "pq_m": 36, "pq_nbits": 8, "train_size": 80_000},
        "sweep": [{"nprobe": p, "rerank": r} for r in (32, 128) for p in (4, 8, 16, 32, 64)],
    },
    "hnsw": {
        # M = 8, ef_construction = 32: the graph build is the costliest step here (~ M x ef_construction)
        "spec": {"kind": "hnsw", "hnsw_storage": "pq", "pq_m": 36, "hnsw_m": 8, "ef_construction": 32},
        "sweep": [{"ef_search": e, "rerank": 64} for e in (16, 32, 64, 128, 256)],
    },
}


def wilson(k: int, n: int) -> list[float]:
    """95% Wilson score interval of k successes in n."""
    if n == 0:
        return [math.nan, math.nan]
    z, p = 1.959964, k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return [round(c - h, 4), round(c + h, 4)]


def _count(mask: np.ndarray) -> dict:
    k, n = int(mask.sum()), int(mask.size)
    return {"k": k, "n": n, "rate": round(k / max(n, 1), 4), "ci95": wilson(k, n)}


def _start(cmd: str, args, **kw) -> tuple:
    """Start a worker process -> (process, its report file, load average at the start)."""
    report = Path(args.work) / f"{cmd}_{kw['name']}.json"
    argv = [sys.executable, __file__, cmd, "--data", args.data, "--index", kw["index"], "--report", str(report)]
    argv += ["--threads", str(args.threads), "--single", str(kw.get("single", args.single))]
    for key in ("config", "sweep", "out_prefix"):
        if key in kw:
            argv += [f"--{key.replace('_', '-')}", kw[key]]
    env = dict(os.environ, OMP_WAIT_POLICY="PASSIVE", PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    if cmd == "_build":  # long jobs yield to the other users of the machine; the short timed queries do not
        argv = ["nice", "-n", "5", *argv]
    return subprocess.Popen(argv, env=env), report, os.getloadavg()


def _finish(job: tuple) -> dict:
    proc, report, load = job
    if proc.wait() != 0:
        raise SystemExit(f"worker {report.stem} failed (exit {proc.returncode})")
    return {**json.loads(report.read_text()), "loadavg_before": load, "loadavg_after": os.getloadavg()}


def _worker(cmd: str, args, **kw) -> dict:
    return _finish(_start(cmd, args, **kw))


def run(args) -> None:
    data = Path(args.data)
    info = json.loads((data / "info.json").read_text())
    meta = np.load(data / "meta.npz")
    args.work = str(data / "work")
    Path(args.work).mkdir(exist_ok=True)
    n_real = info["real_map_frames"]
    q_xy, db_xy = meta["query_xy"], meta["db_xy"]
    # as the evaluation does: queries without any map frame within the radius are left out of R@1
    has_pos = np.linalg.norm(q_xy[:, None] - db_xy[None], axis=-1).min(axis=1) <= args.radius
    test = meta["query_regions"] == "test"

    def correct(top1: np.ndarray) -> np.ndarray:
        real = top1 < n_real
        d = np.linalg.norm(db_xy[np.where(real, top1, 0)] - q_xy, axis=1)
        return real & (d <= args.radius)

    places = np.load(data / "places.npy", mmap_mode="r")
    q = meta["queries"].astype(np.float64)
    db = np.asarray(places[:n_real], np.float64)
    map_only = np.argmin((db**2).sum(1)[None] - 2 * q @ db.T, axis=1)
    results = {
        "command": " ".join(sys.argv),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip(),
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "faiss_threads": args.threads},
        "data": info,
        "radius_m": args.radius,
        "r1_exact_real_map_only": {
            "all": _count(correct(map_only)[has_pos]),
            "test": _count(correct(map_only)[has_pos & test]),
        },
        "queries_without_map_frame_within_radius": int((~has_pos).sum()),
        "indexes": {},
    }
    exact = None
    names = args.indexes.split(",")
    # the builds run side by side (CPU is shared with other users: parallel processes get more of it); the
    # queries run one index at a time, possibly while a longer build is still running (recorded per index)
    builds = {
        n: _start(
            "_build",
            args,
            name=n,
            index=str(Path(args.work) / f"index_{n}"),
            config=json.dumps({**INDEXES[n], "packing": PACKING}),
        )
        for n in names
    }
    for name in names:
        cfg = INDEXES[name]
        index_dir = str(Path(args.work) / f"index_{name}")
        build = _finish(builds[name])
        build["builds_running_during_queries"] = [n for n, b in builds.items() if b[0].poll() is None]
        prefix = str(Path(args.work) / name)
        query = _worker(
            "_query",
            args,
            name=name,
            index=index_dir,
            sweep=json.dumps(cfg["sweep"]),
            out_prefix=prefix,
            single=cfg.get("single", args.single),
        )
        for row in query["settings"]:
            ids = np.load(f"{prefix}_{row['tag']}_ids.npy")
            dist = np.load(f"{prefix}_{row['tag']}_dist.npy")
            if name == "flat":
                exact, exact_dist = ids, dist
            ok = correct(ids[:, 0])
            row["r1"] = {"all": _count(ok[has_pos]), "test": _count(ok[has_pos & test])}
            if exact is not None:
                ok, ok_exact = ok & has_pos, correct(exact[:, 0]) & has_pos
                same = ids[:, 0] == exact[:, 0]
                row["top1_equals_exact"] = _count(same)
                # re-ranked distances are exact: where the top-1 agrees, so does its distance
                row["top1_distance_max_abs_diff_vs_exact"] = float(np.abs(dist[same, 0] - exact_dist[same, 0]).max())
                row["r1_discordant_vs_exact"] = {
                    "exact_only": int((ok_exact & ~ok).sum()),
                    "index_only": int((ok & ~ok_exact).sum()),
                }
        results["indexes"][name] = {"spec": cfg["spec"], "build": build, "query": query}
        for f in Path(index_dir).glob("*"):
            f.unlink()
        write_results(results, Path(args.results))


def write_results(results: dict, out: Path) -> None:
    """<out>.json, <out>.md (tables) and <out>.png (top-1 agreement vs single-query latency)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    (out.with_suffix(".json")).write_text(json.dumps(results, indent=1, default=float))
    d = results["data"]
    lines = [
        f"# Map index at scale: {d['places']:,} places (retrieval only)",
        "",
        f"Generated by `{results['command']}` at commit `{results['commit'][:10]}`; "
        f"{results['machine']['cpus']} shared CPU cores, FAISS on {results['machine']['faiss_threads']} threads.",
        f"Places: {d['real_map_frames']} real map frames (db), {d['other_town_frames']} frames of another town, "
        f"{d['places'] - d['real_map_frames'] - d['other_town_frames']:,} distractors (see the script's docstring); "
        f"{d['queries']} queries (the query session). Model: `{d['checkpoint']}` (epoch {d.get('checkpoint_epoch')}).",
        f"R@1: top-1 is a real map frame within {results['radius_m']} m, over the queries with one within it "
        f"({results['queries_without_map_frame_within_radius']} without are left out); exact search over the real map only: "
        f"{_fmt(results['r1_exact_real_map_only']['all'])} (test region {_fmt(results['r1_exact_real_map_only']['test'])}).",
        "",
        "| index | setting | single ms median / p90 | single CPU ms | batched ms/query (200) | RSS MB (anon + file) "
        "| top-1 = exact | R@1 | R@1 test | build s (CPU s) | load avg |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in results["indexes"].items():
        b = r["build"]
        for row in r["query"]["settings"]:
            m = row["mem_after_mb"]
            agree = row.get("top1_equals_exact")
            lines.append(
                f"| {name} | {row['tag']} | {row['single_ms_median']:.3f} / {row['single_ms_p90']:.3f} "
                f"| {row['single_cpu_ms_mean']:.3f} | {row['batched_ms_per_query']:.3f} "
                f"| {m['VmRSS']:.0f} ({m['RssAnon']:.0f} + {m['RssFile']:.0f}) "
                f"| {_fmt(agree) if agree else '-'} | {_fmt(row['r1']['all'])} | {_fmt(row['r1']['test'])} "
                f"| {b['build_s']:.0f} ({b['build_cpu_s']:.0f}) "
                f"| {r['query']['loadavg_before'][0]:.1f} -> {r['query']['loadavg_after'][0]:.1f} |"
            )
    lines += [
        "",
        "The builds ran side by side; builds still running while an index was queried: "
        + ", ".join(
            f"{n}: {r['build']['builds_running_during_queries'] or 'none'}" for n, r in results["indexes"].items()
        )
        + ".",
        "",
        "Peak RSS while querying (VmHWM, MB): "
        + ", ".join(
            f"{n} {r['query']['settings'][-1]['mem_after_mb']['VmHWM']:.0f}" for n, r in results["indexes"].items()
        )
        + "; while building: "
        + ", ".join(f"{n} {r['build']['build_mem_mb']['VmHWM']:.0f}" for n, r in results["indexes"].items())
        + ".",
    ]
    (out.with_suffix(".md")).write_text("\n".join(lines) + "\n")
    _plot(results, out.with_suffix(".png"))


def _fmt(c: dict) -> str:
    return f"{c['k']}/{c['n']} = {100 * c['rate']:.1f}% [{100 * c['ci95'][0]:.1f}, {100 * c['ci95'][1]:.1f}]"


def _plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, r in results["indexes"].items():
        rows = [s for s in r["query"]["settings"] if "top1_equals_exact" in s]
        groups: dict = {}
        for s in rows:
            key = f"rerank {s['setting']['rerank']}" if "rerank" in s["setting"] else ""
            groups.setdefault(key, []).append(s)
        for key, ss in groups.items():
            x = [s["single_ms_median"] for s in ss]
            y = [100 * s["top1_equals_exact"]["rate"] for s in ss]
            ax.plot(x, y, "o-", label=f"{name} {key}".strip())
            for s, xi, yi in zip(ss, x, y):
                lab = ",".join(f"{v}" for k, v in s["setting"].items() if k != "rerank")
                ax.annotate(lab, (xi, yi), fontsize=7, xytext=(3, -9), textcoords="offset points")
    ax.axvline(1.0, ls="--", c="gray", lw=0.8)
    ax.axhline(99.0, ls="--", c="gray", lw=0.8)
    ax.set_xscale("log")
    ax.set_xlabel("single-query latency, median (ms, log)")
    ax.set_ylabel("top-1 = exact top-1 (% of queries)")
    ax.set_title(
        f"{results['data']['places']:,} places, {results['machine']['faiss_threads']} threads (dashed: targets)"
    )
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("prepare")
    p.add_argument("--checkpoint", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--places", type=int, default=1_000_000)
    p.add_argument("--seed", type=int, default=0)
    p = sub.add_parser("run")
    p.add_argument("--data", required=True)
    p.add_argument("--results", default="experiments/results/bench_scale")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--single", type=int, default=300, help="queries timed one by one per setting")
    p.add_argument("--indexes", default="flat,ivf_pq,hnsw", help="comma-separated subset of INDEXES")
    p.add_argument("--radius", type=float, default=2.0, help="metres: a top-1 within it is correct")
    for name in ("_build", "_query"):
        p = sub.add_parser(name)
        for a in ("--data", "--index", "--report", "--config", "--sweep", "--out-prefix"):
            p.add_argument(a)
        p.add_argument("--threads", type=int, default=2)
        p.add_argument("--single", type=int, default=300)
    args = ap.parse_args()
    {"prepare": prepare, "run": run, "_build": worker_build, "_query": worker_query}[args.cmd](args)


if __name__ == "__main__":
    main()
