"""Scattered rows of a large on-disk array, read without mapping the file into the process.

Maps keep their big per-place arrays on disk (the index's full vectors, the compact BEVs) and read a
few rows per query (the re-ranking shortlist, the top-k candidates' BEVs). Reading them through an
``np.memmap`` would put far more than those rows in the process's resident memory: on a kernel whose
page cache holds large folios, a page fault of a file mapping maps the whole folio (2 MB) around the
row (measured: 16 rows of 576 bytes mapped 14-16 MB of a 16 MB file), so resident memory grows with the
map. :class:`RowReader` reads each row with ``os.preadv`` into one output array instead: the file
stays in the page cache, shared and reclaimable, and nothing of it is mapped.
"""

from __future__ import annotations

import os

import numpy as np


class RowReader:
    """Rows ``arr[rows]`` of an array; positional reads for a file-backed ``np.memmap``, plain indexing
    for an array in memory. ``arr``: (N, ...) C-contiguous; the file is opened on the first read."""

    def __init__(self, arr: np.ndarray):
        self.arr = arr
        self.filename = getattr(arr, "filename", None)
        self.row_shape = arr.shape[1:]
        self.row_bytes = int(np.prod(self.row_shape, dtype=np.int64)) * arr.dtype.itemsize
        self.offset = int(getattr(arr, "offset", 0))
        self._fd: int | None = None

    def __call__(self, rows) -> np.ndarray:
        """(len(rows), ...) copy of the rows (any integer array, flattened)."""
        rows = np.asarray(rows, np.int64).ravel()
        if self.filename is None:
            return np.ascontiguousarray(self.arr[rows])
        if len(rows) and (rows.min() < 0 or rows.max() >= len(self.arr)):
            raise IndexError(f"{self.filename}: rows out of range [0, {len(self.arr)})")
        if self._fd is None:
            self._fd = os.open(self.filename, os.O_RDONLY)
        out = np.empty((len(rows), *self.row_shape), self.arr.dtype)
        buf, rb = memoryview(out.reshape(-1).view(np.uint8)), self.row_bytes
        for i, r in enumerate(rows.tolist()):  # one positional read per requested row (a query's few)
            os.preadv(self._fd, [buf[i * rb : (i + 1) * rb]], self.offset + r * rb)
        return out

    def __del__(self):
        if getattr(self, "_fd", None) is not None:
            os.close(self._fd)
