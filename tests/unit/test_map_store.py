"""Map store (format 2): streamed write, round trip, a failed save keeps the old map, refusals name the file."""

from __future__ import annotations

import numpy as np
import pytest

from bevpr.inference.bev_projection import BEVProjection
from bevpr.inference.errors import LocalizeError
from bevpr.inference.index import IndexSpec
from bevpr.inference.map import LocalizationMap
from bevpr.inference.map_store import MapBatch, MapDescriptors, write_map

D = 32
HEADER = {"session": "db", "region": None, "dataset_root": "/data", "fingerprint": {"descriptor_dim": D}}


def places(n: int, seed: int = 0, bev: bool = True):
    g = np.random.default_rng(seed)
    d = g.normal(size=(n, D)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return {
        "descriptors": d,
        "positions": g.uniform(-50, 50, (n, 2)),
        "yaws": g.uniform(-np.pi, np.pi, n),
        "frame_ids": np.arange(n, dtype=np.int64) + 1000,
        "frames": np.arange(n, dtype=np.int64),
        "bev": g.normal(size=(n, 4, 8, 8)).astype(np.float16) if bev else None,
    }


def batches(p: dict, size: int = 64, fail_at: int | None = None):
    for s in range(0, len(p["descriptors"]), size):
        if fail_at is not None and s >= fail_at:
            raise OSError("disk full")
        yield MapBatch(**{k: (None if v is None else v[s : s + size]) for k, v in p.items()})


def test_round_trip_streams_every_part(tmp_path):
    p = places(300)
    proj = {"bev_mean": np.zeros(8, np.float32), "bev_basis": np.eye(8, 4, dtype=np.float32)}
    write_map(tmp_path / "m", batches(p), HEADER, IndexSpec(kind="hnsw"), side_arrays=lambda: proj, progress=False)
    m = LocalizationMap.load(tmp_path / "m")
    assert len(m) == 300 and isinstance(m.descriptors, MapDescriptors) and m.descriptors.shape == (300, D)
    np.testing.assert_array_equal(m.descriptors[[3, 7]], p["descriptors"][[3, 7]])
    np.testing.assert_array_equal(m.positions, p["positions"])
    np.testing.assert_array_equal(m.frame_ids, p["frame_ids"])
    assert isinstance(m.bev, np.memmap) and m.bev.shape == (300, 4, 8, 8)
    np.testing.assert_array_equal(m.bev[[0, 299]], p["bev"][[0, 299]])
    assert isinstance(m.bev_projection, BEVProjection) and m.bev_projection.dims == 4
    assert m.meta["bev_bytes_per_place"] == 4 * 8 * 8 * 2 and m.index.spec.kind == "hnsw"
    d, i = m.index.search(p["descriptors"][:10], 3)
    assert (i[:, 0] == np.arange(10)).all() and np.allclose(d[:, 0], 0, atol=1e-6)


def test_in_memory_map_saves_and_searches_the_same(tmp_path):
    p = places(200, bev=False)
    m = LocalizationMap(
        **{k: v for k, v in p.items() if k != "bev"},
        session="db",
        region="test",
        dataset_root="/d",
        fingerprint={"descriptor_dim": D},
        meta={"checkpoint": "x.ckpt"},
        index_spec=IndexSpec(kind="hnsw"),
    )
    q = p["descriptors"][:20] + 0.01
    before = m.index.search(q, 4)
    m.save(tmp_path / "m")
    back = LocalizationMap.load(tmp_path / "m")
    after = back.index.search(q, 4)
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(before[0], after[0])  # same exact re-ranking: bit-identical distances
    assert back.region == "test" and back.meta["checkpoint"] == "x.ckpt" and back.bev is None


def test_failed_save_keeps_the_previous_map(tmp_path):
    path = tmp_path / "m"
    write_map(path, batches(places(200)), HEADER, progress=False)
    files = sorted(f.name for f in path.iterdir())
    with pytest.raises(OSError, match="disk full"):
        write_map(path, batches(places(500, seed=1), fail_at=256), HEADER, progress=False)
    bad = places(200, seed=2)
    bad["yaws"][150] = np.nan
    with pytest.raises(ValueError, match=r"map .*: 'yaws' row 150 is not finite"):
        write_map(path, batches(bad), HEADER, progress=False)
    bad = places(200, seed=2)
    bad["descriptors"][77, 0] = np.inf
    with pytest.raises(ValueError, match=r"map .*: row 77 is not finite"):
        write_map(path, batches(bad), HEADER, progress=False)
    assert sorted(f.name for f in path.iterdir()) == files  # nothing of the failed saves is left
    m = LocalizationMap.load(path)
    assert len(m) == 200 and m.frame_ids[0] == 1000
    write_map(path, batches(places(100, seed=3)), HEADER, progress=False)  # a good save replaces it, old files go
    assert len(LocalizationMap.load(path)) == 100 and len(list(path.glob("places-*.npz"))) == 1
    assert len(list(path.glob("index-*"))) == 1 and len(list(path.glob("bev-*"))) == 1


def test_bad_input_and_corrupt_files_are_refused(tmp_path):
    path = tmp_path / "m"
    with pytest.raises(ValueError, match="no descriptors"):
        write_map(path, iter([]), HEADER, progress=False)
    wide = places(10)
    wide["descriptors"] = np.ones((10, 48), np.float32)
    with pytest.raises(ValueError, match=r"expected \(N, 32\) descriptors, got a chunk of shape \(10, 48\)"):
        write_map(path, batches(wide), HEADER, progress=False)
    short = places(10)
    short["frames"] = short["frames"][:5]
    with pytest.raises(ValueError, match="has 10 descriptors but 5 'frames'"):
        write_map(path, batches(short), HEADER, progress=False)
    assert not (path / "map.json").exists()
    write_map(path, batches(places(100)), HEADER, progress=False)
    bev_file = next(path.glob("bev-*.f16"))
    bev_file.write_bytes(bev_file.read_bytes()[:-2])
    with pytest.raises(LocalizeError, match=f"map {bev_file}: expected 51200 bytes of float16"):
        LocalizationMap.load(path)
    npz = next(path.glob("places-*.npz"))
    npz.write_bytes(b"garbage")
    with pytest.raises(LocalizeError, match=f"map {npz}: does not match map.json"):
        LocalizationMap.load(path)
    write_map(path, batches(places(100)), HEADER, progress=False)
    for f in next(path.glob("index-*")).glob("vectors-*"):
        f.unlink()
    with pytest.raises(LocalizeError, match=r"map .*index-.*vectors-.*: expected 12800 bytes"):
        LocalizationMap.load(path)


def test_row_reader_reads_memmap_rows_without_mapping_them(tmp_path):
    """RowReader gives arr[rows] of a file-backed memmap (any offset, dtype, row shape) by positional
    reads, and of an in-memory array by indexing; out-of-range rows are an error naming the file."""
    from bevpr.inference.rows import RowReader

    a = np.random.default_rng(0).normal(size=(50, 3, 4)).astype(np.float16)
    path = tmp_path / "bev.f16"
    np.save(path, a)  # .npy: data after a header, so the memmap has an offset
    mm = np.load(str(path) + ".npy", mmap_mode="r")
    rows = np.array([[7, 0], [49, 7]])
    np.testing.assert_array_equal(RowReader(mm)(rows), a[rows.ravel()])
    np.testing.assert_array_equal(RowReader(a)(rows), a[rows.ravel()])
    with pytest.raises(IndexError, match=r"bev\.f16\.npy: rows out of range"):
        RowReader(mm)([50])
