"""What index to build and how to search it: :class:`IndexSpec` (the ``index`` config group's keys).

Kept apart from :mod:`bevpr.inference.index` (the built index) so configs can be validated without FAISS
state; the FAISS factory strings and the small-map fallback live here too.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace

import faiss
import numpy as np

from bevpr.errors import ConfigError

log = logging.getLogger(__name__)

KINDS = ("flat", "hnsw", "ivf_pq")


@dataclass
class IndexSpec:
    """How to index a map (the ``index`` config group; fields are its keys).

    kind: flat | hnsw | ivf_pq. rerank: shortlist size re-ranked exactly (at least the k asked for).
    hnsw_m: graph degree; ef_construction / ef_search: HNSW beam widths; hnsw_storage: flat | sq8 | pq.
    nlist: IVF cells (null: about 2 sqrt(N), a power of two); nprobe: cells visited per query.
    pq_m: bytes per product-quantized code (null: stored_dim / 4 rounded to a divisor); pq_nbits: 8.
    train_size: vectors sampled to train k-means / PQ. chunk_size: vectors per streamed batch.
    threads: FAISS threads (null: FAISS's default). resident_budget_mb: no effect (kept so that
    maps saved by earlier versions load): re-ranking reads its rows and keeps nothing mapped.
    """

    kind: str = "flat"
    rerank: int = 64
    hnsw_m: int = 16
    ef_construction: int = 64
    ef_search: int = 64
    hnsw_storage: str = "flat"
    nlist: int | None = None
    nprobe: int = 16
    pq_m: int | None = None
    pq_nbits: int = 8
    train_size: int = 100_000
    chunk_size: int = 16_384
    threads: int | None = None
    resident_budget_mb: float = 32.0

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f"index.kind: '{self.kind}' is not one of {'|'.join(KINDS)}")
        if self.hnsw_storage not in ("flat", "sq8", "pq"):
            raise ConfigError(f"index.hnsw_storage: '{self.hnsw_storage}' is not one of flat|sq8|pq")
        for k in ("rerank", "hnsw_m", "ef_construction", "ef_search", "nprobe", "pq_nbits", "train_size", "chunk_size"):
            if int(getattr(self, k)) < 1:
                raise ConfigError(f"index.{k}: must be a positive integer, got {getattr(self, k)}")

    @classmethod
    def from_config(cls, cfg: Mapping | None) -> IndexSpec:
        """From a config mapping (e.g. the composed ``index`` group); unknown keys are an error naming them."""
        cfg = dict(cfg or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(cfg) - names - {"_target_"})
        if unknown:
            raise ConfigError(f"index: unknown key(s) {unknown}; expected some of {sorted(names)}")
        return cls(**{k: v for k, v in cfg.items() if k in names})

    def factory(self, dim: int, n: int) -> str:
        """The FAISS ``index_factory`` string for ``n`` vectors of ``dim`` (stored) dimensions."""
        if self.kind == "flat":
            return "Flat"
        pq_m = self.pq_m or _divisor_near(dim, max(dim // 4, 1))
        if dim % pq_m:
            raise ConfigError(f"index.pq_m: {pq_m} does not divide the stored descriptor dimension {dim}")
        if self.kind == "hnsw":
            storage = {"flat": "", "sq8": "_SQ8", "pq": f"_PQ{pq_m}x{self.pq_nbits}"}[self.hnsw_storage]
            return f"HNSW{self.hnsw_m}{storage}"
        return f"IVF{self.nlist_for(n)}_HNSW32,PQ{pq_m}x{self.pq_nbits}"

    def nlist_for(self, n: int) -> int:
        if self.nlist:
            return int(self.nlist)
        return int(min(max(2 ** round(np.log2(2 * np.sqrt(max(n, 1)))), 16), 65536))


def small_map_fallback(spec: IndexSpec, n: int) -> IndexSpec:
    """Too few places to train k-means / PQ codebooks: exact search (fast at that size anyway)."""
    uses_pq = spec.kind == "ivf_pq" or (spec.kind == "hnsw" and spec.hnsw_storage == "pq")
    need = max(2**spec.pq_nbits if uses_pq else 1, spec.nlist_for(n) if spec.kind == "ivf_pq" else 1)
    if n >= need:
        return spec
    log.warning(
        "index: %d places are too few for index.kind=%s (needs >= %d); using exact flat search", n, spec.kind, need
    )
    return replace(spec, kind="flat")


def quiet_small_training(index, n_train: int) -> None:
    """FAISS warns once per PQ sub-quantizer when k-means has < 39 points a centroid: warn once instead."""
    for part in (index, getattr(index, "storage", None)):
        pq = getattr(faiss.downcast_index(part), "pq", None) if part is not None else None
        if pq is not None and n_train < 39 * pq.ksub:
            log.warning("index: %d training vectors for %d PQ centroids (FAISS advises >= 39 each)", n_train, pq.ksub)
            pq.cp.min_points_per_centroid = 1


def _divisor_near(dim: int, target: int) -> int:
    divs = [d for d in range(1, dim + 1) if dim % d == 0]
    return min(divs, key=lambda d: (abs(d - target), -d))
