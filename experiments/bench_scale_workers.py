"""Scale benchmark, step 2: the worker processes (one index build, or one index's timed queries).

Started by ``bench_scale.py run`` as ``bench_scale.py _build`` / ``_query`` in fresh processes, so that the
resident memory a query worker reports is the loaded index's (numpy + FAISS; torch is never imported here).
Each writes its measurements to ``--report`` (JSON).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from bevpr.data.files import atomic_write_text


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
    atomic_write_text(args.report, json.dumps(res))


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
    atomic_write_text(args.report, json.dumps(res))
