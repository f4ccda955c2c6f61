"""NetVLAD head: equal to a reference loop, unit norm, sector-shift invariant, wired into the model config."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from bevpr.models.aggregators_netvlad import NetVLADHead


def _reference(head: NetVLADHead, x: torch.Tensor) -> torch.Tensor:
    """Loop over samples, clusters and cells: V_k = sum_n a_k(n) (x_n - c_k), intra-norm, L2."""
    B, C, H, W = x.shape
    out = []
    for b in range(B):
        feats = F.normalize(x[b].reshape(C, -1), dim=0)  # (C, N)
        logits = head.assign.weight[:, :, 0, 0] @ feats + head.assign.bias[:, None]  # (K, N)
        a = torch.softmax(logits, dim=0)
        vs = []
        for k in range(head.clusters):
            v = torch.zeros(C, dtype=x.dtype)
            for n in range(feats.shape[1]):
                v += a[k, n] * (feats[:, n] - head.centroids[k])
            vs.append(F.normalize(v, dim=0))
        out.append(F.normalize(torch.cat(vs), dim=0))
    return torch.stack(out)


def test_netvlad_matches_reference_loop_and_is_unit_norm():
    torch.manual_seed(0)
    head = NetVLADHead(in_channels=6, clusters=3, alpha=2.0).double()
    with torch.no_grad():
        head.assign.weight.add_(0.3 * torch.randn_like(head.assign.weight))  # not only the centroid init
    x = torch.randn(2, 6, 3, 5, dtype=torch.float64)
    got = head(x)
    assert got.shape == (2, 18)
    torch.testing.assert_close(got, _reference(head, x), atol=1e-10, rtol=0)
    torch.testing.assert_close(got.norm(dim=1), torch.ones(2, dtype=torch.float64))


def test_netvlad_polar_bev_invariant_to_sector_shift_and_projection_dim():
    torch.manual_seed(1)
    head = NetVLADHead(in_channels=8, clusters=4, out_dim=16)
    polar = torch.randn(2, 8, 5, 12)
    d = head(polar)
    assert d.shape == (2, 16) and head.out_dim == 16
    torch.testing.assert_close(head(torch.roll(polar, 5, dims=-1)), d, atol=1e-5, rtol=0)
    assert (d[0] - d[1]).abs().max() > 1e-3  # different places, different descriptors


def test_netvlad_refuses_wrong_channels():
    with pytest.raises(ValueError, match=r"expects \(B, 8, H, W\)"):
        NetVLADHead(in_channels=8)(torch.randn(1, 4, 2, 2))


def test_aggregator_netvlad_builds_for_panorama_and_bev():
    from hydra import compose, initialize_config_dir
    from hydra.utils import instantiate

    from bevpr.study.spec import STUDY_DIR

    with initialize_config_dir(config_dir=str(STUDY_DIR.parent), version_base="1.3"):
        for enc in ("panorama", "deformable"):
            cfg = compose("train", overrides=[f"encoder={enc}", "aggregator=netvlad", "debug=fast"])
            head = instantiate(cfg.aggregator)
            assert isinstance(head, NetVLADHead) and head.in_channels == cfg.encoder.out_channels
            assert head.out_dim == 256


def test_netvlad_under_bf16_autocast_computes_in_fp32():
    torch.manual_seed(2)
    head = NetVLADHead(in_channels=8, clusters=4)
    x = torch.randn(2, 8, 4, 6)
    ref = head(x)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        got = head(x.bfloat16())
    assert got.dtype == torch.float32
    torch.testing.assert_close(got, head(x.bfloat16().float()), atol=1e-6, rtol=0)  # only the input's rounding
    assert (got - ref).abs().max() < 0.05


def _clustered_cells(k: int = 8, c: int = 16, per: int = 120, noise: float = 0.05, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    centres = F.normalize(torch.randn(k, c, generator=g), dim=1)
    cells = centres.repeat_interleave(per, 0) + noise * torch.randn(k * per, c, generator=g)
    return centres, cells, torch.arange(k).repeat_interleave(per)


def _fit(head: NetVLADHead, cells: torch.Tensor) -> float:
    """Mean cosine of the cells to their nearest centroid (1 = every cell on a centroid)."""
    return float((F.normalize(cells, dim=1) @ head.centroids.detach().T).max(dim=1).values.mean())


def test_kmeans_init_puts_the_centroids_on_the_features_and_the_assignment_follows_them():
    centres, cells, label = _clustered_cells(seed=1)  # not the head's seed: its random centroids are other vectors
    head = NetVLADHead(in_channels=16, clusters=8, alpha=10.0)
    random_fit = _fit(head, cells)
    head.init_from_features(cells)
    # k-means may merge two of the 8 groups (a local minimum), never leave the centroids where random ones are
    assert random_fit < 0.6 and _fit(head, cells) > 0.9
    assert (centres @ head.centroids.detach().T).max(dim=1).values.gt(0.99).sum() >= 4
    assert torch.allclose(head.centroids.norm(dim=1), torch.ones(8), atol=1e-5)
    # the assignment conv goes with the centroids: its argmax is the nearest centroid of every cell
    x = F.normalize(cells, dim=1)
    logits = head.assign.weight[:, :, 0, 0] @ x.T + head.assign.bias[:, None]
    assert torch.equal(logits.argmax(0), (x @ head.centroids.detach().T).argmax(1))
    with pytest.raises(ValueError, match=r"expected \(N, 16\)"):
        head.init_from_features(cells[:, :4])
    with pytest.raises(ValueError, match="aggregator.init: expected one of"):
        NetVLADHead(in_channels=16, clusters=8, init="kmean")


def test_kmeans_init_measures_alpha_so_the_nearest_centroid_weighs_100_times_the_second():
    """Cells crowded in a small cap of the sphere (as an untrained backbone's): alpha = 10 assigns them almost
    uniformly; the measured alpha gives a mean log-ratio of ln(100) between a cell's first and second cluster."""
    g = torch.Generator().manual_seed(3)
    cells = F.normalize(torch.ones(2000, 32) + 0.15 * torch.randn(2000, 32, generator=g), dim=1)
    head = NetVLADHead(in_channels=32, clusters=8, alpha=10.0)

    def assignment(h):
        return torch.softmax(h.assign.weight[:, :, 0, 0] @ cells.T + h.assign.bias[:, None], dim=0)  # (K, N)

    with torch.no_grad():
        head.set_centroids(F.normalize(torch.ones(8, 32) + 0.15 * torch.randn(8, 32, generator=g), dim=1))
        assert assignment(head).max(0).values.mean() < 0.3  # alpha = 10 in the cap: near-uniform
        head.init_from_features(cells)
        top2 = torch.log(assignment(head)).topk(2, dim=0).values
    assert head.alpha > 10.0
    assert float((top2[0] - top2[1]).mean()) == pytest.approx(float(np.log(100.0)), rel=1e-3)


class _TinyModel(torch.nn.Module):
    """Stands in for a PlaceModel: features with a BatchNorm, then the NetVLAD head as ``aggregator``."""

    def __init__(self, head: NetVLADHead):
        super().__init__()
        self.norm = torch.nn.BatchNorm2d(16)
        self.aggregator = head

    def forward(self, batch):
        return {"descriptor": self.aggregator(self.norm(batch["x"]))}


def test_init_from_batches_clusters_the_heads_input_without_moving_batchnorm_statistics():
    from bevpr.models.aggregators_netvlad import init_netvlad_from_batches

    centres, cells, _ = _clustered_cells(per=60, seed=1)
    fmap = cells.reshape(4, 6, 20, 16).permute(0, 3, 1, 2).contiguous()  # 4 batches' worth of (B, C, H, W)
    batches = [{"x": fmap[i : i + 1]} for i in range(4)]
    head = NetVLADHead(in_channels=16, clusters=8, init="kmeans", init_samples=300)
    model = _TinyModel(head).train()
    before = head.centroids.detach().clone()
    n = init_netvlad_from_batches(model, batches)
    assert n == 300  # stopped once 300 cells were in (3 batches of 120), then drew 300 of them
    assert model.training and torch.equal(model.norm.running_mean, torch.zeros(16)), "eval mode while recording"
    assert not torch.allclose(head.centroids, before)
    # the head clusters what it receives (the BatchNorm's output in eval mode: the input itself here)
    seen = cells[:360]  # the 3 batches recorded: 6 of the 8 groups
    assert _fit(head, seen) > 0.9 and _fit(NetVLADHead(in_channels=16, clusters=8), seen) < 0.6
    random_head = NetVLADHead(in_channels=16, clusters=8, init="random")
    assert init_netvlad_from_batches(_TinyModel(random_head), batches) == 0


def test_training_sets_the_clusters_before_its_first_step_and_not_when_resuming():
    """PlaceRecognitionModule.on_fit_start: k-means of the head's input on training batches, then rank 0's clusters
    (broadcast) for every rank; a resumed fit keeps the checkpoint's clusters."""
    import types

    from bevpr.data import keys
    from bevpr.training.module import PlaceRecognitionModule
    from tests.fixtures.config import compose_train

    over = ("encoder=panorama", "aggregator=netvlad", "debug=fast", "paths.output_dir=unused")
    cfg = compose_train(*over, "aggregator.init=kmeans")
    H, W = cfg.datamodule.panorama_size
    batches = [{keys.PANORAMA: torch.randn(4, 3, H, W)} for _ in range(3)]
    rank0 = F.normalize(torch.randn(16, cfg.encoder.out_channels), dim=1)
    seen: list[torch.Tensor] = []

    def broadcast(x, src=0):  # this rank sends its (centroids, alpha); rank 0's come back
        seen.append(x[0].clone())
        return rank0, 7.0

    def fit_start(ckpt_path):
        m = PlaceRecognitionModule(cfg)
        dm = types.SimpleNamespace(train_dataloader=lambda: iter(batches))
        strategy = types.SimpleNamespace(batch_to_device=lambda b: b, broadcast=broadcast)
        m._trainer = types.SimpleNamespace(ckpt_path=ckpt_path, datamodule=dm, strategy=strategy)
        before = m.model.aggregator.centroids.detach().clone()
        m.on_fit_start()
        return before, m.model.aggregator

    before, head = fit_start(None)
    assert len(seen) == 1 and not torch.allclose(seen[0], before), "this rank's k-means moved the clusters"
    torch.testing.assert_close(head.centroids.detach(), rank0)  # then rank 0's clusters are the ones kept
    assert head.alpha == 7.0  # rank 0's sharpness too, or the ranks' assignment convs would differ
    torch.testing.assert_close(head.assign.bias.detach(), -7.0 * rank0.square().sum(1))
    before, head = fit_start("last.ckpt")
    assert len(seen) == 1 and torch.equal(head.centroids.detach(), before)
    cfg = compose_train(*over)  # the default, init=random: the random clusters stay
    before, head = fit_start(None)
    assert head.init == "random" and len(seen) == 1 and torch.equal(head.centroids.detach(), before)
