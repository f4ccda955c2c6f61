"""Mixed precision: resolution of ``precision=auto`` (CPU flags, CUDA bf16 support, mocked), what the
config and checkpoint record, the fp32 islands inside a bf16-mixed model, and bf16 vs fp32 descriptors."""

from __future__ import annotations

import copy

import pytest
import torch

from bevpr.models import precision as prec
from bevpr.models.encoders.common import project_to_views
from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder
from bevpr.models.place_model import PlaceModel
from tests.fixtures.rig_models import distinct_places, place_model, rig_batch


def _no_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)


@pytest.mark.parametrize(
    "flags,expected",
    [({"avx512f", "amx_bf16", "amx_tile"}, "bf16-mixed"), ({"avx512f", "avx512_bf16"}, "bf16-mixed"),
     ({"avx2", "fma"}, "32-true"), (set(), "32-true")],
)  # fmt: skip
def test_auto_on_cpu_follows_the_native_bf16_flags(monkeypatch, flags, expected):
    _no_cuda(monkeypatch)
    monkeypatch.setattr(prec, "_cpu_flags", lambda: flags)
    got, why = prec.resolve_precision("auto", "cpu")
    assert got == expected
    assert ("AMX-BF16" in why or "AVX512-BF16" in why) if expected == "bf16-mixed" else ("bf16" in why)


def test_cpu_model_reads_whole_keys_and_names_family_and_model():
    """``model`` must not be read off the ``model name`` line (nor the reverse), whatever their order, and two
    EPYCs of different families must be told apart in the results files."""
    info = "processor\t: 0\nvendor_id\t: AuthenticAMD\nmodel name\t: AMD EPYC\ncpu family\t: 23\nmodel\t\t: 1\nflags\t\t: fpu avx2\n"
    assert prec.cpu_model(info) == "AMD EPYC (family 23, model 1)"
    assert prec._cpuinfo("model", info) == "1" and prec._cpuinfo("flags", info) == "fpu avx2"
    assert prec.cpu_model("model name\t: Some CPU\n") == "Some CPU"  # no family/model lines (e.g. aarch64)
    assert prec.cpu_model("") == "unknown"


def test_auto_without_onednn_is_fp32(monkeypatch):
    monkeypatch.setattr(prec, "_cpu_flags", lambda: {"amx_bf16"})
    monkeypatch.setattr(torch.backends.mkldnn, "is_available", lambda: False)
    assert prec.resolve_precision("auto", "cpu")[0] == "32-true"


@pytest.mark.parametrize("bf16,expected", [(True, "bf16-mixed"), (False, "16-mixed")])
def test_auto_on_gpu_uses_bf16_where_supported(monkeypatch, bf16, expected):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: bf16)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a, **k: "MockGPU")
    assert prec.resolve_precision("auto", "gpu")[0] == expected
    assert prec.resolve_precision("auto", "auto")[0] == expected
    assert prec.resolve_precision("32-true", "gpu") == ("32-true", "set explicitly")


def test_trainer_gpu_config_resolves_to_bf16_mixed(monkeypatch):
    from hydra import compose, initialize_config_dir

    from tests.fixtures.config import CONF

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *a, **k: True)
    monkeypatch.setattr(torch.cuda, "get_device_name", lambda *a, **k: "MockGPU")
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=["trainer=gpu"])
    assert cfg.precision == "auto"
    assert prec.resolve_config_precision(cfg) == "bf16-mixed"
    assert cfg.trainer.precision == "bf16-mixed"  # Lightning's plugin gets the resolved value
    with initialize_config_dir(str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=["trainer=cpu", "precision=32-true"])
    prec.resolve_config_precision(cfg)
    assert cfg.trainer.precision == "32-true"


def test_bad_precision_names_the_key():
    with pytest.raises(ValueError, match=r"precision='fp8'.*expected one of auto, 32-true, bf16-mixed"):
        prec.resolve_precision("fp8")
    with pytest.raises(ValueError, match="precision=bf16-true.*bf16-mixed"):
        prec.resolve_precision("bf16-true")
    with pytest.raises(ValueError, match="resolve 'auto' first"):
        PlaceModel(torch.nn.Identity(), torch.nn.Identity(), torch.nn.Identity(), precision="auto")


def _small_cfg(precision=None):
    cfg = {
        "model": {"num_rings": 40, "num_sectors": 120, "bev_channels": 16},
        "backbone": {"_target_": "bevpr.models.backbones.ImageBackbone", "name": "tiny", "out_channels": 16},
        "encoder": {"_target_": "bevpr.models.encoders.vanilla_bev.VanillaBEVEncoder", "in_channels": 16,
                    "out_channels": 16, "bev_range": 32.0, "z_range": [0.0, 8.0], "grid_size": 16, "num_heights": 2},
        "aggregator": {"_target_": "bevpr.models.aggregators.DFTHead", "in_channels": 16},
        "fusion": {"_target_": None, "out_channels": 16},
        "optimizer": {"_target_": "torch.optim.Adam", "_partial_": True, "lr": 1e-3},
        "scheduler": None,
    }  # fmt: skip
    if precision is not None:
        cfg["precision"] = precision
    return cfg


def test_checkpoint_config_records_the_resolved_precision(monkeypatch, tmp_path):
    from bevpr.training.module import PlaceRecognitionModule

    _no_cuda(monkeypatch)
    monkeypatch.setattr(prec, "_cpu_flags", lambda: {"amx_bf16"})
    module = PlaceRecognitionModule(_small_cfg("auto"))
    assert module.hparams["cfg"]["precision"] == "bf16-mixed" and module.model.precision == "bf16-mixed"
    path = tmp_path / "m.ckpt"
    torch.save({"state_dict": module.state_dict(), "hyper_parameters": dict(module.hparams),
                "pytorch-lightning_version": "2.0.0"}, path)  # fmt: skip
    # another machine (no native bf16) loads the same model, with the same numerics
    monkeypatch.setattr(prec, "_cpu_flags", lambda: {"avx2"})
    loaded = PlaceRecognitionModule.load_from_checkpoint(str(path), map_location="cpu", weights_only=False)
    assert loaded.model.precision == "bf16-mixed"
    # a config without the key (checkpoints from before mixed precision) is an fp32 model
    assert PlaceRecognitionModule(_small_cfg()).model.precision == "32-true"


def test_geometry_stays_fp32_inside_bf16_autocast():
    batch = rig_batch(2)
    enc = DeformableBEVEncoder(8, 8, bev_range=32.0, z_range=[0.0, 8.0], grid_size=8, num_anchors=2)
    pts = enc.anchors.view(-1, 3)
    uv32, valid32 = project_to_views(pts, batch, (48, 96), torch.float32)
    feats = torch.randn(2, 4, 8, 6, 12)
    views32 = enc._views(batch, (48, 96), (6, 12), torch.float32)
    q = (enc.query + enc.pos)[views32.index]
    loc32, w32 = enc.layers[0].cross_attn.locations_and_weights(q, views32)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        uv, valid = project_to_views(pts, batch, (48, 96), torch.bfloat16)
        views = enc._views(batch, (48, 96), (6, 12), torch.bfloat16)
        loc, w = enc.layers[0].cross_attn.locations_and_weights(q.to(torch.bfloat16), views)
        bev = enc(feats, batch)
    assert uv.dtype == torch.float32 and torch.equal(uv, uv32) and torch.equal(valid, valid32)
    assert loc.dtype == torch.float32 and w.dtype == torch.float32
    # the only difference: the query itself rounded to bf16 before the fp32 offset/weight layers
    torch.testing.assert_close(loc, loc32, atol=2e-3, rtol=0)
    torch.testing.assert_close(w, w32, atol=2e-3, rtol=0)
    assert bev.shape == (2, 8, 8, 8) and torch.isfinite(bev).all()


@pytest.mark.parametrize("kind,tol", [("vanilla", 0.0125), ("deformable", 0.0025)])
def test_bf16_and_fp32_descriptors_agree_and_retrieve_alike(kind, tol):
    """Same weights, same batch: bf16-mixed descriptors lie within ``tol`` (L2 between unit descriptors;
    measured 0.011 vanilla, 0.002 deformable) of the fp32 ones, and bf16 queries retrieve from the fp32
    map (a map built on a machine without bf16) the fp32 top-1 wherever the fp32 top-1/top-2 margin
    exceeds 4 x tol (a distance moves by at most 2 tol). Random-init models separate places by only
    ~4x the bf16 error, so the issue's 10x-margin rule is checked on a trained checkpoint by
    ``experiments/precision_agreement.py``."""
    fp32_model = place_model(kind)
    bf16_model = copy.deepcopy(fp32_model)
    bf16_model.precision = "bf16-mixed"
    db = distinct_places(10, seed=1)
    with torch.no_grad():
        d32 = fp32_model(db)["descriptor"]
        d16 = bf16_model(db)["descriptor"]
    assert d16.dtype == torch.float32
    err = (d16 - d32).norm(dim=1)
    assert 0 < err.max() <= tol, f"max descriptor difference {err.max():.4f}"  # > 0: bf16 really ran
    dist32 = torch.cdist(d32, d32)
    top2 = dist32.topk(2, largest=False)
    sure = (top2.values[:, 1] - top2.values[:, 0]) > 4 * tol
    assert sure.sum() >= 2  # the check has something to check
    assert torch.equal(torch.cdist(d16, d32).argmin(1)[sure], top2.indices[sure, 0])
