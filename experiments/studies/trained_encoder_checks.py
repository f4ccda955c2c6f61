"""The deformable review's checks on a TRAINED checkpoint's encoder (no training, no data):

    python experiments/studies/trained_encoder_checks.py <run>/checkpoints/last.ckpt

Prints how far the layer-0 sampling offsets moved from their initialisation (feature pixels), the 90 deg
yaw-equivariance error of the encoder on the default rig (random non-negative features), and how much of the
BEV's spatial pattern is image-independent (cosine of centred BEVs of unrelated inputs and of zero input).
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from deformable_review import equivariance_error, rig_batch  # noqa: E402

from bevpr.models.encoders.deformable_bev import DeformableBEVEncoder, _direction_bias  # noqa: E402


def main(ckpt_path: str) -> None:
    ck = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    cfg = yaml.safe_load((Path(ckpt_path).parents[1] / "config.yaml").read_text())
    e = cfg["encoder"]
    sd = {k[len("model.encoder.") :]: v for k, v in ck["state_dict"].items() if k.startswith("model.encoder.")}
    keys = ("grid_size", "num_anchors", "num_heads", "num_points", "num_layers")
    enc = DeformableBEVEncoder(
        in_channels=int(e["in_channels"]), out_channels=int(e["out_channels"]), bev_range=float(e["bev_range"]),
        z_range=tuple(e["z_range"]), **{k: int(e[k]) for k in keys},
    ).eval()  # fmt: skip
    enc.load_state_dict(sd)
    H, A, P = enc.num_heads, enc.num_anchors, enc.num_points
    ca = enc.layers[0].cross_attn
    with torch.no_grad():
        off = ca.sampling_offsets(enc.query + enc.pos)
    d = (off - _direction_bias(H, A, P)).abs()
    mag = off.view(-1, H, A, P, 2).norm(dim=-1).mean((0, 1, 2))
    print(
        f"step {ck.get('global_step')}: layer-0 offsets moved from init by {float(d.mean()):.3f} px (mean), "
        f"{float(d.max()):.3f} px (max); |offset| per point {[round(float(m), 3) for m in mag]} (init 1, 2, ...)"
    )
    b = rig_batch()
    C, V = enc.in_channels, b["images"].shape[1]
    torch.manual_seed(0)
    f1, f2 = torch.randn(2, 1, V, C, 12, 24).relu()
    print(f"yaw equivariance error (90 deg, default rig): {equivariance_error(enc, b, f1):.3f}")
    with torch.no_grad():
        x1, x2, z = (enc(x, b)[0].flatten(1) for x in (f1, f2, torch.zeros_like(f1)))

    def cos(a, c):
        a, c = a - a.mean(1, keepdim=True), c - c.mean(1, keepdim=True)
        return float(torch.nn.functional.cosine_similarity(a.flatten(), c.flatten(), dim=0))

    print(f"centred BEVs: cos(unrelated inputs) {cos(x1, x2):.3f}, cos(input, zero input) {cos(x1, z):.3f}")


if __name__ == "__main__":
    main(sys.argv[1])
