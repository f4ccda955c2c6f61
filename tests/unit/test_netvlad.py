"""NetVLAD head: equal to a reference loop, unit norm, sector-shift invariant, wired into the model config."""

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
