"""LightningModule wrapping :class:`~bevpr.models.place_model.PlaceModel` with batch-hard triplet
mining, the yaw loss, optimizers, schedulers and logging.

The whole resolved config is the module's only hyper-parameter (``hparams.cfg``), so every checkpoint
carries it and ``PlaceRecognitionModule.load_from_checkpoint(path)`` rebuilds the model.
"""

from __future__ import annotations

import logging
import random

import lightning as L
import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from bevpr.data import keys
from bevpr.geometry.transforms import wrap_angle
from bevpr.models.precision import as_fp32, fp32, resolve_config_precision
from bevpr.models.yaw import yaw_bins
from bevpr.training.losses import triplet_margin_loss, yaw_cross_entropy
from bevpr.training.mining import batch_hard, pair_masks

log = logging.getLogger(__name__)


class NonFiniteLossError(FloatingPointError):
    """The loss became NaN or infinite; the message names the step and the batch."""


def pairwise_l2(x: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """(B, D) -> (B, B) Euclidean distances with a gradient-safe square root."""
    sq = (x * x).sum(1)
    d2 = sq[:, None] + sq[None, :] - 2.0 * x @ x.t()
    return d2.clamp_min(eps).sqrt()


class PlaceRecognitionModule(L.LightningModule):
    """Args:
    cfg: the composed train config (dict or DictConfig): groups backbone/encoder/aggregator/fusion/
        lidar, node model, loss {margin, yaw_weight, positive_radius, negative_radius}, optimizer (a
        ``_target_`` such as ``torch.optim.Adam``, instantiated with ``params``), scheduler (a ``_target_``
        instantiated with ``optimizer``, plus ``interval``: epoch | step; or null).
    """

    def __init__(self, cfg: dict | DictConfig):
        super().__init__()
        if isinstance(cfg, DictConfig):
            cfg = OmegaConf.to_container(cfg, resolve=True)
        if cfg.get("precision") == "auto":  # recorded resolved: the checkpoint names the numerics it was trained in
            resolve_config_precision(cfg)
        self.save_hyperparameters({"cfg": cfg})
        from bevpr.models.build import build_place_model

        self.cfg = OmegaConf.create(cfg)
        self.model = build_place_model(self.cfg)
        loss = self.cfg.get("loss", {}) or {}
        data = self.cfg.get("data", {}) or {}
        self.margin = float(loss.get("margin", 0.2))
        self.yaw_weight = float(loss.get("yaw_weight", 0.001))
        self.positive_radius = float(loss.get("positive_radius", data.get("positive_radius", 2.0)))
        self.negative_radius = float(loss.get("negative_radius", data.get("negative_radius", 3.0)))

    def on_fit_start(self) -> None:
        """NetVLAD's k-means cluster initialisation from training batches, before the first step (not when
        resuming: the checkpoint holds the learned clusters). Under DDP rank 0's clusters and alpha are broadcast."""
        import itertools

        from bevpr.models.aggregators_netvlad import NetVLADHead, init_netvlad_from_batches

        head = getattr(self.model, "aggregator", None)
        if not isinstance(head, NetVLADHead) or head.init != "kmeans" or self.trainer.ckpt_path:
            return
        dm = self.trainer.datamodule
        if dm is None:
            raise ValueError("aggregator.init=kmeans needs the training's datamodule (or set aggregator.init=random)")
        batches = (self.trainer.strategy.batch_to_device(b) for b in itertools.islice(dm.train_dataloader(), 8))
        n = init_netvlad_from_batches(self.model, batches, head)
        # every rank clustered its own batches: all take rank 0's centroids and sharpness
        centroids, head.alpha = self.trainer.strategy.broadcast((head.centroids.detach().cpu(), head.alpha), src=0)
        head.set_centroids(centroids)
        log.info(
            "netvlad: %d clusters from k-means of %d training feature cells, alpha %.4g", head.clusters, n, head.alpha
        )

    # ----------------------------------------------------------------- forward
    def forward(self, batch: dict) -> dict:
        return self.model(batch)

    def compute_loss(self, batch: dict, out: dict) -> dict[str, torch.Tensor]:
        """Mining, triplet and yaw losses, always in fp32 with autocast off (whatever ``precision``)."""
        with fp32(out["descriptor"].device):
            return self._compute_loss(batch, out)

    def _compute_loss(self, batch: dict, out: dict) -> dict[str, torch.Tensor]:
        desc = as_fp32(out["descriptor"])
        dist = pairwise_l2(desc)
        pos, neg = pair_masks(batch[keys.POSITION], self.positive_radius, self.negative_radius)
        mined = batch_hard(dist, pos, neg)
        trip, active = triplet_margin_loss(mined, self.margin)
        res = {"triplet_loss": trip, "active_triplets": active}
        v = mined.valid
        res["pos_dist"] = mined.pos_dist[v].mean().detach() if v.any() else torch.zeros((), device=desc.device)
        res["neg_dist"] = mined.neg_dist[v].mean().detach() if v.any() else torch.zeros((), device=desc.device)
        yaw_loss = torch.zeros((), device=desc.device)
        head = getattr(self.model, "yaw_head", None)
        if head is not None and "polar_bev" in out and self.yaw_weight > 0:
            has_pos = pos.any(dim=1)
            if has_pos.any():
                a = torch.nonzero(has_pos).squeeze(1)
                p = mined.positive[a]
                rel = wrap_angle(batch[keys.YAW][a] - batch[keys.YAW][p])  # query (anchor) vs reference
                logits = head.pair_logits(out["polar_bev"], a, p)  # = head(polar[a], polar[p]), one FFT per BEV
                yaw_loss = yaw_cross_entropy(logits, yaw_bins(rel, logits.shape[-1]))
        res["yaw_loss"] = yaw_loss
        res["loss"] = trip + self.yaw_weight * yaw_loss
        return res

    def training_step(self, batch: dict, batch_idx: int) -> torch.Tensor:
        out = self.model(batch)
        res = self.compute_loss(batch, out)
        loss = res["loss"]
        if not torch.isfinite(loss):
            raise NonFiniteLossError(
                f"non-finite loss ({loss.item()}; triplet {res['triplet_loss'].item()}, yaw {res['yaw_loss'].item()}) "
                f"at global step {self.global_step}, epoch {self.current_epoch}, batch {batch_idx} "
                f"(split indices {batch[keys.INDEX].tolist()}); training stopped"
            )
        B = len(batch[keys.INDEX])
        self.log("train/loss", loss, on_step=True, on_epoch=True, prog_bar=True, batch_size=B)
        for k in ("triplet_loss", "yaw_loss", "active_triplets", "pos_dist", "neg_dist"):
            self.log(f"train/{k}", res[k], on_step=True, on_epoch=False, batch_size=B)
        self.log(
            "train/lr", self.trainer.optimizers[0].param_groups[0]["lr"], on_step=True, on_epoch=False, batch_size=B
        )
        return loss

    def on_before_optimizer_step(self, optimizer) -> None:
        """Log ``train/grad_norm``: the total L2 norm of all gradients, before any clipping
        (``trainer.gradient_clip_val``). Spikes of it are what clipping cuts (docs/design.md, "Gradient
        clipping"). One fused norm over the parameters, well under 1% of a step."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if grads:
            norm = torch.nn.utils.get_total_norm(grads, norm_type=2.0)
            self.log("train/grad_norm", norm.float(), on_step=True, on_epoch=False, batch_size=1)

    def _eval_step(self, batch: dict) -> dict:
        out = self.model(batch)
        res = {"descriptor": out["descriptor"].detach().float(), "index": batch[keys.INDEX]}
        if "polar_bev" in out:
            res["polar_bev"] = out["polar_bev"].detach()
        if out.get("branch_descriptors"):
            res["branch_descriptors"] = {k: v.detach().float() for k, v in out["branch_descriptors"].items()}
        return res

    def validation_step(self, batch: dict, batch_idx: int) -> dict:
        return self._eval_step(batch)

    def test_step(self, batch: dict, batch_idx: int) -> dict:
        return self._eval_step(batch)

    def predict_step(self, batch: dict, batch_idx: int) -> dict:
        return self._eval_step(batch)

    # ----------------------------------------------------------------- optim
    def configure_optimizers(self):
        opt = instantiate(self.cfg.optimizer, params=[p for p in self.parameters() if p.requires_grad])
        sched_cfg = self.cfg.get("scheduler")
        if sched_cfg is None or sched_cfg.get("_target_") in (None, "null"):
            return opt
        sched_cfg = OmegaConf.to_container(sched_cfg, resolve=True)
        interval = sched_cfg.pop("interval", "epoch")
        sched = instantiate(sched_cfg, optimizer=opt)
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": interval}}

    # ----------------------------------------------------------------- exact resume
    def on_save_checkpoint(self, checkpoint: dict) -> None:
        name, key, pos, has_gauss, gauss = np.random.get_state()  # noqa: NPY002 (global state, for exact resume)
        checkpoint["rng_states"] = {  # plain types and tensors only: loadable with weights_only=True
            "torch": torch.get_rng_state(),
            "numpy": [str(name), torch.from_numpy(key.astype(np.int64)), int(pos), int(has_gauss), float(gauss)],
            "python": random.getstate(),
        }

    def on_load_checkpoint(self, checkpoint: dict) -> None:
        st = checkpoint.get("rng_states")
        if st:
            torch.set_rng_state(st["torch"])
            name, key, pos, has_gauss, gauss = st["numpy"]
            np.random.set_state((name, key.numpy().astype(np.uint32), pos, has_gauss, gauss))  # noqa: NPY002
            random.setstate(st["python"])
