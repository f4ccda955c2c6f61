"""Scale benchmark, step 1: the places and queries (descriptors of the trained model, plus distractors).

    python experiments/bench_scale.py prepare --checkpoint RUN_OR_CKPT --out DIR [--places 1000000]

The places (rows of ``DIR/places.npy``, N x D float32, written in chunks to a memmap) are, in order:
1. the real map: every frame of the ``db`` session of the checkpoint's world, embedded by the model;
2. another town: every frame of a second synthetic world (``data.seed`` + 1, ``world.size=tiny``), embedded;
3. distractors, made in the model's own descriptor space: the channel-reduced polar BEV (the DFT head's
   circular conv, what the descriptor is computed from) of a random real-map or other-town frame is
   perturbed and passed through the model's DFT aggregator, so every distractor is a genuine DFT
   descriptor of a real-valued polar BEV. Perturbations: per-cell Gaussian noise (sigma 0.1..0.6 of the
   BEV's std), per-ring gains (1 +- 0.2), and for half of them a blend with a second frame (weight
   0.5..0.9 on the first). A quarter start from real-map frames: near-duplicates of true matches, the
   hard ones; the rest from the other town.
Queries (``DIR/meta.npz``): every frame of the ``query`` session (another season and time of day; 35%
driven the other way), with their positions and regions. ``DIR/info.json`` says what was made, from
which checkpoint, and how long it took.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from bevpr.data.files import atomic_write_text

CHUNK = 8192


def _embed(loc, root, session):
    """Descriptors (N, D), reduced polar BEVs (N, c, R, S) float32, xy (N, 2), regions (N,) of a session."""
    import torch

    ds = loc.dataset(root, session, None)
    descs, reduced = [], []
    for batch in loc._loader(ds, 16, 0):
        out = loc.embed(batch)
        descs.append(out["descriptor"].numpy())
        with torch.inference_mode():
            reduced.append(loc.model.aggregator.reduce(out["polar_bev"].float()).numpy())
    sess = ds.split.sessions[0]
    return np.concatenate(descs), np.concatenate(reduced), ds.split.xy.copy(), sess.regions[ds.split.frame]


def prepare(args) -> None:
    import torch
    from omegaconf import OmegaConf

    from bevpr.data.datamodule import resolve_dataset_root
    from bevpr.inference import Localizer
    from bevpr.inference.packing import packing_for_model

    torch.set_grad_enabled(False)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    loc = Localizer.from_checkpoint(args.checkpoint)
    if packing_for_model(loc.model) is None:
        raise SystemExit(
            f"{args.checkpoint}: the benchmark makes DFT distractors and needs a model with aggregator=dft"
        )
    data = OmegaConf.create(loc.cfg["data"])
    root = resolve_dataset_root(OmegaConf.to_container(data, resolve=True))
    other = OmegaConf.merge(data, {"seed": int(data.get("seed", 0)) + 1, "world": {"size": "tiny"}})
    t_other = time.time()
    other_root = resolve_dataset_root(OmegaConf.to_container(other, resolve=True))
    t_other = time.time() - t_other
    db_d, db_r, db_xy, db_reg = _embed(loc, root, "db")
    q_d, _, q_xy, q_reg = _embed(loc, root, "query")
    ot = [_embed(loc, other_root, s) for s in ("db", "query")]
    ot_d, ot_r = np.concatenate([o[0] for o in ot]), np.concatenate([o[1] for o in ot])
    dft = loc.model.aggregator.dft
    err = np.abs(dft(torch.from_numpy(db_r[:64])).numpy() - db_d[:64]).max()
    assert err < 1e-4, f"the distractor path differs from the model's descriptor by {err}"
    t_embed = time.time() - t0

    n_real, n_other = len(db_d), len(ot_d)
    n = max(int(args.places), n_real + n_other)
    places = np.lib.format.open_memmap(out / "places.npy", "w+", np.float32, (n, db_d.shape[1]))
    places[:n_real], places[n_real : n_real + n_other] = db_d, ot_d
    source = np.zeros(n, np.int8)  # 0 real map, 1 other town, 2 distractor of a real frame, 3 of an other-town one
    source[n_real : n_real + n_other] = 1
    pool = torch.from_numpy(np.concatenate([db_r, ot_r]))
    std = float(pool.std())
    g = torch.Generator().manual_seed(args.seed)
    t1 = time.time()
    for s in range(n_real + n_other, n, CHUNK):
        b = min(CHUNK, n - s)
        from_real = torch.rand(b, generator=g) < 0.25
        first = torch.where(
            from_real,
            torch.randint(0, n_real, (b,), generator=g),
            n_real + torch.randint(0, n_other, (b,), generator=g),
        )
        x = pool[first]
        blend = torch.rand(b, generator=g) < 0.5
        w = torch.where(blend, 0.5 + 0.4 * torch.rand(b, generator=g), torch.ones(b))[:, None, None, None]
        x = w * x + (1 - w) * pool[torch.randint(0, len(pool), (b,), generator=g)]
        x = x * (1 + 0.2 * torch.randn(b, 1, x.shape[2], 1, generator=g))
        x = x + (0.1 + 0.5 * torch.rand(b, 1, 1, 1, generator=g)) * std * torch.randn(x.shape, generator=g)
        places[s : s + b] = dft(x).numpy()
        source[s : s + b] = np.where(from_real.numpy(), 2, 3)
    places.flush()
    np.savez(
        out / "meta.npz", source=source, db_xy=db_xy, db_regions=db_reg, queries=q_d, query_xy=q_xy, query_regions=q_reg
    )
    ck = torch.load(loc.checkpoint_path, map_location="cpu", weights_only=False)
    info = {
        "checkpoint": str(loc.checkpoint_path),
        "checkpoint_epoch": ck.get("epoch"),
        "checkpoint_global_step": ck.get("global_step"),
        "dataset_root": str(root),
        "other_town_root": str(other_root),
        "places": n,
        "real_map_frames": n_real,
        "other_town_frames": n_other,
        "queries": len(q_d),
        "descriptor_dim": int(db_d.shape[1]),
        "other_town_render_s": round(t_other, 1),
        "embed_s": round(t_embed, 1),
        "distractors_s": round(time.time() - t1, 1),
        "seed": args.seed,
    }
    atomic_write_text(out / "info.json", json.dumps(info, indent=1))
    print(json.dumps(info, indent=1))
