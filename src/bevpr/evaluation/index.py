"""Exact nearest-neighbour search over descriptors (FAISS ``IndexFlatL2``; numpy fallback)."""

from __future__ import annotations

import numpy as np

try:  # pragma: no cover - import guard
    import faiss

    HAVE_FAISS = True
except ImportError:  # pragma: no cover
    faiss = None
    HAVE_FAISS = False


class FlatL2Index:
    """Exact L2 search. ``search`` returns Euclidean (not squared) distances.

    Args:
        dim: descriptor dimension D.
        use_faiss: use FAISS when installed (default); otherwise a blocked numpy brute force.
    """

    def __init__(self, dim: int, use_faiss: bool = True):
        self.dim = int(dim)
        self.use_faiss = bool(use_faiss and HAVE_FAISS)
        self._index = faiss.IndexFlatL2(self.dim) if self.use_faiss else None
        self._db: np.ndarray | None = None

    def __len__(self) -> int:
        if self.use_faiss:
            return int(self._index.ntotal)
        return 0 if self._db is None else len(self._db)

    def add(self, descriptors: np.ndarray) -> None:
        """Add database descriptors (N, D)."""
        x = np.ascontiguousarray(descriptors, dtype=np.float32)
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"FlatL2Index.add: expected (N, {self.dim}) descriptors, got {x.shape}")
        if self.use_faiss:
            self._index.add(x)
        else:
            self._db = x if self._db is None else np.concatenate([self._db, x])

    def search(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` neighbours of queries (M, D) -> distances (M, k) float32 and indices (M, k) int64.

        ``k`` is clipped to the database size. Ties are broken by index (FAISS and the fallback agree).
        """
        q = np.ascontiguousarray(queries, dtype=np.float32)
        if q.ndim != 2 or q.shape[1] != self.dim:
            raise ValueError(f"FlatL2Index.search: expected (M, {self.dim}) queries, got {q.shape}")
        n = len(self)
        if n == 0:
            raise ValueError("FlatL2Index.search: the database is empty")
        k = min(int(k), n)
        if self.use_faiss:
            d2, idx = self._index.search(q, k)
        else:
            d2 = np.empty((len(q), k), np.float32)
            idx = np.empty((len(q), k), np.int64)
            db_sq = (self._db.astype(np.float64) ** 2).sum(1)
            for s in range(0, len(q), 1024):
                qq = q[s : s + 1024].astype(np.float64)
                dd = (qq**2).sum(1)[:, None] + db_sq[None] - 2.0 * qq @ self._db.T.astype(np.float64)
                order = np.argsort(dd, axis=1, kind="stable")[:, :k]
                idx[s : s + 1024] = order
                d2[s : s + 1024] = np.take_along_axis(dd, order, axis=1)
        return np.sqrt(np.maximum(d2, 0.0)).astype(np.float32), idx.astype(np.int64)
