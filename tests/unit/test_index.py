"""Map index: DFT packing keeps distances, exact re-ranking, top-1 agreement, atomic save, refusals."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from bevpr.inference.index import IndexFileError, IndexSpec, MapIndex
from bevpr.inference.packing import DFTPacking, packing_for_model
from bevpr.models.aggregators import DFTHead


def dft_descriptors(n: int, rings=40, sectors=120, channels=8, reduced=1, seed=0, base=None, noise=0.0):
    """Real DFT descriptors: random polar BEVs (or ``base`` + noise) through a DFT head with random weights."""
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(1)  # the same head for every call
    head = DFTHead(channels, reduced_channels=reduced, crop=16)
    bev = torch.rand(n, channels, rings, sectors, generator=g) if base is None else base
    bev = bev + noise * torch.rand(bev.shape, generator=g)
    with torch.no_grad():
        return head(bev).numpy(), bev


@pytest.mark.parametrize("rings,sectors,reduced", [(40, 120, 1), (40, 120, 2), (16, 120, 1), (16, 16, 1), (17, 33, 1)])
def test_dft_packing_keeps_every_distance(rings, sectors, reduced):
    d, _ = dft_descriptors(60, rings, sectors, channels=4, reduced=reduced)
    p = DFTPacking(rings, sectors, 16, reduced)
    q = p.pack(d)
    full = np.linalg.norm(d[:, None] - d[None], axis=-1)
    packed = np.linalg.norm(q[:, None] - q[None], axis=-1)
    np.testing.assert_allclose(packed, full, atol=2e-6)
    np.testing.assert_allclose(q @ q.T, d @ d.T, atol=2e-6)
    np.testing.assert_allclose(p.unpack(q), d, atol=1e-7)
    if rings > 16 and sectors > 16:  # the count: 112 mirrored of 256, 144 kept per channel
        assert (p.num_pairs, p.packed_dim) == (112, 144 * reduced)
    if (rings, sectors) == (16, 16):  # the edge row / column mirror themselves: 4 self-paired, 126 pairs
        assert (p.num_pairs, p.packed_dim) == (126, 130)


def test_dft_packing_refuses_non_symmetric_vectors_and_detects_the_model():
    p = DFTPacking(40, 120, 16, 1)
    x = np.random.default_rng(0).random((4, 256)).astype(np.float32)
    with pytest.raises(ValueError, match="row 0 is not the DFT magnitude"):
        p.check(x)

    class M(torch.nn.Module):
        is_bev, num_rings, num_sectors, fusion = True, 40, 120, None

    m = M()
    m.aggregator = DFTHead(8, reduced_channels=2)
    assert packing_for_model(m) == DFTPacking(40, 120, 16, 2)
    m.aggregator = torch.nn.Identity()  # e.g. GeM: no packing, full vectors
    assert packing_for_model(m) is None


@pytest.fixture(scope="module")
def data():
    """2000 map places on a 12-d family of polar BEVs (places along a route are not isotropic noise), 150
    queries = perturbed copies of known places: each query's exact nearest place is its source."""
    g = torch.Generator().manual_seed(0)
    basis = torch.rand(12, 2, 40, 120, generator=g)
    bev = torch.einsum("nk,kcrs->ncrs", torch.rand(2000, 12, generator=g), basis)
    db, bev = dft_descriptors(2000, channels=2, base=bev, noise=0.02, seed=1)
    rows = np.random.default_rng(1).choice(len(db), 150, replace=False)
    q, _ = dft_descriptors(150, channels=2, base=bev[rows], noise=0.01, seed=2)
    return db, q, rows


def brute(db, q, k):
    q, db = q.astype(np.float64), db.astype(np.float64)
    d = np.sqrt(np.maximum((q**2).sum(1)[:, None] + (db**2).sum(1)[None] - 2 * q @ db.T, 0))
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    return np.take_along_axis(d, idx, axis=1), idx


SPECS = {
    "flat": IndexSpec(kind="flat"),
    "hnsw": IndexSpec(kind="hnsw", hnsw_m=8, ef_construction=32, ef_search=32, rerank=32),
    "hnsw_pq": IndexSpec(kind="hnsw", hnsw_storage="pq", hnsw_m=8, ef_construction=32, rerank=32, pq_m=16),
    "ivf_pq": IndexSpec(kind="ivf_pq", nlist=32, nprobe=8, rerank=32, pq_m=16),
}


@pytest.mark.parametrize("name", list(SPECS))
def test_index_distances_are_exact_and_top1_agrees(tmp_path, data, name):
    db, q, rows = data
    p = DFTPacking(40, 120, 16, 1)
    idx = MapIndex.build(tmp_path / name, np.array_split(db, 5), SPECS[name], packing=p, progress=False)
    assert (len(idx), idx.stored_dim) == (2000, 144)
    dist, ids = idx.search(q, 5)
    # distances returned are the exact L2 distances to the full (unpacked) map descriptors
    np.testing.assert_allclose(dist, np.linalg.norm(q[:, None] - db[ids], axis=-1), atol=2e-6)
    exact_d, exact_i = brute(db, q, 5)
    assert (exact_i[:, 0] == rows).all()  # the easy case: each query's nearest place is its source
    agree = (ids[:, 0] == exact_i[:, 0]).mean()
    assert agree >= (1.0 if name == "flat" else 0.99), agree
    if name == "flat":
        np.testing.assert_array_equal(ids, exact_i)
        np.testing.assert_allclose(dist, exact_d, atol=2e-6)
    again = MapIndex.load(tmp_path / name, dim=256, verify=True)
    np.testing.assert_array_equal(again.search(q, 5)[1], ids)
    np.testing.assert_allclose(again.descriptors(ids[:, 0]), db[ids[:, 0]], atol=1e-6)


def test_unpacked_index_for_other_descriptors(tmp_path):
    x = np.random.default_rng(0).normal(size=(500, 32)).astype(np.float32)
    idx = MapIndex.build(tmp_path / "i", [x], IndexSpec(kind="hnsw", rerank=16), progress=False)
    d, i = idx.search(x[:20] + 1e-3, 3)
    assert idx.stored_dim == 32 and (i[:, 0] == np.arange(20)).all()
    np.testing.assert_allclose(d, np.linalg.norm(x[:20, None] + 1e-3 - x[i], axis=-1), atol=1e-5)


def test_tiny_map_falls_back_to_flat(tmp_path):
    x = np.random.default_rng(0).normal(size=(50, 16)).astype(np.float32)
    idx = MapIndex.build(tmp_path / "i", [x], IndexSpec(kind="ivf_pq"), progress=False)
    assert idx.meta["kind"] == "flat" and (idx.search(x, 1)[1][:, 0] == np.arange(50)).all()


def test_failed_build_keeps_the_previous_index(tmp_path, data):
    db, q, _ = data
    path = tmp_path / "map"
    old = MapIndex.build(path, [db[:1000]], IndexSpec(kind="hnsw"), progress=False)
    before = sorted(p.name for p in path.iterdir())
    ref = old.search(q, 3)

    def failing():
        yield db[:500]
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        MapIndex.build(path, failing(), IndexSpec(kind="hnsw"), progress=False)
    bad = db[:600].copy()
    bad[417, 3] = np.nan
    with pytest.raises(ValueError, match=r"map descriptors: row 417 is not finite"):
        MapIndex.build(path, [bad], IndexSpec(kind="hnsw"), progress=False, source="map descriptors")
    assert sorted(p.name for p in path.iterdir()) == before  # nothing half-written left behind
    again = MapIndex.load(path, dim=256)
    assert len(again) == 1000
    np.testing.assert_array_equal(again.search(q, 3)[1], ref[1])
    # a successful rebuild replaces it and removes the old files
    new = MapIndex.build(path, [db[:2000]], IndexSpec(kind="hnsw"), progress=False)
    assert len(MapIndex.load(path)) == 2000 and len(list(path.glob("vectors-*"))) == 1
    assert new.meta["vectors_file"] != old.meta["vectors_file"]


def test_refusals_name_the_file(tmp_path, data):
    db, q, _ = data
    path = tmp_path / "map"
    with pytest.raises(ValueError, match="no descriptors"):
        MapIndex.build(path, [], IndexSpec(), progress=False)
    with pytest.raises(ValueError, match=r"expected \(N, 256\)"):
        MapIndex.build(path, [db[:10], db[:10, :100]], IndexSpec(), progress=False)
    assert not (path / "index.json").exists() and not list(path.glob("vectors-*"))
    with pytest.raises(IndexFileError, match="index.json: missing"):
        MapIndex.load(path)
    idx = MapIndex.build(path, [db[:400]], IndexSpec(kind="hnsw"), progress=False)
    with pytest.raises(IndexFileError, match="holds 256-d descriptors, the model gives 128-d"):
        MapIndex.load(path, dim=128)
    with pytest.raises(ValueError, match="query descriptors: row 1 is not finite"):
        idx.search(np.stack([q[0], np.full(256, np.nan, np.float32)]), 1)
    with pytest.raises(ValueError, match=r"queries must be \(M, 256\)"):
        idx.search(q[:, :10], 1)
    fi = path / idx.meta["index_file"]
    fi.write_bytes(fi.read_bytes()[:100])
    with pytest.raises(IndexFileError, match=f"index {fi}: missing or its sha1 differs"):
        MapIndex.load(path)
    vf = path / idx.meta["vectors_file"]
    vf.write_bytes(vf.read_bytes()[:-4])
    with pytest.raises(IndexFileError, match=f"index {vf}: expected 409600 bytes"):
        MapIndex.load(path)
    (path / "index.json").write_text("{not json")
    with pytest.raises(IndexFileError, match="index.json: not valid JSON"):
        MapIndex.load(path)
    (path / "index.json").write_text(json.dumps({"format_version": 99}))
    with pytest.raises(IndexFileError, match="format_version 99, expected 1"):
        MapIndex.load(path)


def test_spec_from_config_names_bad_keys():
    assert IndexSpec.from_config({"kind": "ivf_pq", "nprobe": 4}).nprobe == 4
    with pytest.raises(ValueError, match=r"index: unknown key\(s\) \['nprob'\]"):
        IndexSpec.from_config({"kind": "ivf_pq", "nprob": 4})
    with pytest.raises(ValueError, match="index.kind: 'annoy' is not one of flat|hnsw|ivf_pq"):
        IndexSpec(kind="annoy")
    assert IndexSpec(kind="ivf_pq").factory(144, 1_000_000) == "IVF2048_HNSW32,PQ36x8"


@pytest.mark.parametrize("name", ["flat", "hnsw", "ivf_pq"])
def test_index_config_group_matches_the_spec(name):
    from pathlib import Path

    from omegaconf import OmegaConf

    cfg = OmegaConf.to_container(OmegaConf.load(Path(__file__).parents[2] / "conf" / "index" / f"{name}.yaml"))
    assert IndexSpec.from_config(cfg).kind == name  # every key of the group is an IndexSpec field


def _mapping_rss_kb(path) -> int:
    """Resident KB of this process's mappings of ``path`` (/proc/self/smaps)."""
    total, inside = 0, False
    for line in open("/proc/self/smaps"):
        if line[:1].isdigit() or line[:1] in "abcdef":
            inside = line.rstrip().endswith(str(path))
        elif inside and line.startswith("Rss:"):
            total += int(line.split()[1])
    return total


@pytest.mark.skipif(not Path("/proc/self/smaps").is_file(), reason="needs Linux /proc")
def test_rerank_reads_rows_without_mapping_the_vector_file(tmp_path):
    """Re-ranking reads its shortlisted rows (a page-cached file mapped by a large folio per row would
    put the whole file in resident memory): after many queries nothing of the file is resident in this
    process, and the distances are the exact ones of the vectors."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(32768, 128)).astype(np.float32)
    MapIndex.build(tmp_path / "i", [x], IndexSpec(kind="hnsw", hnsw_storage="pq", pq_m=16, rerank=16), progress=False)
    idx = MapIndex.load(tmp_path / "i")
    vec_file = next((tmp_path / "i").glob("vectors-*.f32"))
    q = x[:300] + 0.01
    dist, ids = idx.search(q, 5)
    assert _mapping_rss_kb(vec_file) == 0
    np.testing.assert_allclose(dist, np.linalg.norm(x[ids] - q[:, None], axis=-1), rtol=1e-5)
    np.testing.assert_array_equal(idx.descriptors(ids[:3, 0]), x[ids[:3, 0]])
