"""Lightning callbacks: Recall@N with FAISS at validation / test end, and the data-wait monitor.

:class:`RecallCallback` collects the descriptors (and polar BEVs for the yaw error) that the
module's ``validation_step`` / ``test_step`` return with their split indices, gathers them across
DDP ranks (evaluation samplers pad and interleave: duplicates are dropped by index), searches the
evaluates each query session of the split against the database
(:func:`bevpr.evaluation.split_eval.evaluate_split`) and logs, per query session ``<s>``,
``<stage>/<s>/<key>`` for the keys of :mod:`bevpr.evaluation.retrieval` (``R@1|5|10|25``, ``R@1%``,
``R@1_at_<r>m``, ``queries_evaluated``, ``yaw_err_p50``, ``branch_<name>/R@1``, ...), and the main (first)
session's also as ``<stage>/<key>`` (what checkpoints monitor: ``val/R@1``). With TensorBoard it adds an
image grid: queries beside their top-1 retrieval, green border when correct.

It writes no file: the per-session evaluations stay in ``evaluations[stage]`` and the entry points write
``test_metrics.json`` / ``test_summary.json`` / ``test_queries.csv`` with
:func:`bevpr.reporting.run_files.write_stage_files`.
"""

from __future__ import annotations

import json
import logging
import math
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from lightning.pytorch.callbacks import Callback

from bevpr.data.files import atomic_write_text
from bevpr.evaluation.retrieval import flat_metrics
from bevpr.evaluation.split_eval import evaluate_split

log = logging.getLogger(__name__)


class RecallCallback(Callback):
    """Args:
    n_values: N of Recall@N at the revisit radius.
    radii: radii (metres) for R@1 / R@5 at each radius.
    revisit_radius: metres; None takes the datamodule's ``revisit_radius``.
    csv_top_k: retrieved database places kept per query (the per-query table / test CSV).
    grid_queries: queries shown in the TensorBoard image grid (0: none).
    yaw_error: estimate yaw of the top-1 pairs by phase correlation when polar BEVs are output.
    max_polar_mb: keep polar BEVs (float16, CPU) only up to this size; beyond, skip the yaw error.
    output_dir: unused (kept so that older configs load); files are written by the entry points.
    """

    def __init__(
        self,
        n_values: Sequence[int] = (1, 5, 10, 25),
        radii: Sequence[float] = (2.0, 5.0, 10.0, 20.0),
        revisit_radius: float | None = None,
        csv_top_k: int = 10,
        grid_queries: int = 8,
        yaw_error: bool = True,
        max_polar_mb: float = 1024.0,
        output_dir: str | None = None,
    ):
        super().__init__()
        self.n_values = [int(n) for n in n_values]
        self.radii = [float(r) for r in radii]
        self.revisit_radius = revisit_radius
        self.csv_top_k = int(csv_top_k)
        self.grid_queries = int(grid_queries)
        self.yaw_error = yaw_error
        self.max_polar_bytes = float(max_polar_mb) * 2**20
        self.output_dir = output_dir
        self.results: dict[str, dict] = {}  # stage -> flat metrics of its last evaluation
        self.evaluations: dict[str, dict] = {}  # stage -> {session: SessionEval} (written by bevpr.reporting)
        self._reset()

    def _reset(self, expected_rows: int = 0) -> None:
        self._desc, self._idx = [], []
        self._branches: dict[str, list[torch.Tensor]] = {}
        self._polar_dropped = False
        # polar BEVs go into one buffer of the split's size, allocated at the first batch: per-batch chunks
        # plus their concatenation and de-duplicating copy held the stack up to three times (a fusion test
        # split's polar BEVs are gigabytes)
        self._expected_rows = int(expected_rows)
        self._polar_buffer: torch.Tensor | None = None
        self._polar_rows = 0

    # ----------------------------------------------------------------- collection
    def _collect(self, outputs) -> None:
        if not isinstance(outputs, dict) or "descriptor" not in outputs:
            return
        self._desc.append(outputs["descriptor"].detach())
        self._idx.append(outputs["index"].detach())
        for name, d in (outputs.get("branch_descriptors") or {}).items():
            self._branches.setdefault(name, []).append(d.detach())
        p = outputs.get("polar_bev")
        if p is not None and self.yaw_error and not self._polar_dropped:
            self._keep_polar(p.detach())

    def _keep_polar(self, p: torch.Tensor) -> None:
        """Copy a batch of polar BEVs (b, C, R, S) into the float16 CPU buffer, or drop them all when the
        split's polar BEVs would exceed ``max_polar_mb`` (known at the first batch from the split size, so
        nothing is collected in vain; checked again should more rows come than the split announced)."""
        per_row = p[0].numel() * 2
        needed = self._polar_rows + len(p)
        rows = max(self._expected_rows, needed)
        if rows * per_row > self.max_polar_bytes:
            self._polar_dropped, self._polar_buffer = True, None
            log.warning(
                "recall: polar BEVs (%d x %s, %.0f MB) exceed max_polar_mb=%s; yaw error not evaluated",
                rows, tuple(p.shape[1:]), rows * per_row / 2**20, self.max_polar_bytes / 2**20,
            )  # fmt: skip
            return
        old = self._polar_buffer
        if old is None or needed > len(old):  # first batch, or more rows than announced: (re)allocate
            cap = max(rows, 2 * len(old) if old is not None else 0)
            self._polar_buffer = torch.empty(
                (min(cap, int(self.max_polar_bytes // per_row)), *p.shape[1:]), dtype=torch.float16
            )
            if old is not None:
                self._polar_buffer[: self._polar_rows] = old[: self._polar_rows]
        self._polar_buffer[self._polar_rows : needed] = p
        self._polar_rows = needed

    @staticmethod
    def _rows_per_rank(trainer, dataset) -> int:
        n = len(dataset) if dataset is not None else 0
        return -(-n // max(int(getattr(trainer, "world_size", 1) or 1), 1))  # DistributedSampler pads to this

    def on_validation_epoch_start(self, trainer, pl_module) -> None:
        self._reset(self._rows_per_rank(trainer, getattr(trainer.datamodule, "val_set", None)))

    def on_test_epoch_start(self, trainer, pl_module) -> None:
        self._reset(self._rows_per_rank(trainer, getattr(trainer.datamodule, "test_set", None)))

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        if not trainer.sanity_checking:
            self._collect(outputs)

    def on_test_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0) -> None:
        self._collect(outputs)

    def on_validation_epoch_end(self, trainer, pl_module) -> None:
        if trainer.sanity_checking or not self._desc:
            return
        self._finish(trainer, pl_module, "val", trainer.datamodule.val_set)

    def on_test_epoch_end(self, trainer, pl_module) -> None:
        if self._desc:
            self._finish(trainer, pl_module, "test", trainer.datamodule.test_set)

    # ----------------------------------------------------------------- evaluation
    def _gathered(self, pl_module) -> tuple[np.ndarray, np.ndarray, torch.Tensor | None, dict[str, np.ndarray]]:
        desc = torch.cat(self._desc)
        idx = torch.cat(self._idx)
        polar = self._polar_buffer[: self._polar_rows] if self._polar_buffer is not None else None
        branches = {k: torch.cat(v) for k, v in self._branches.items()}
        trainer = pl_module.trainer
        if trainer.world_size > 1:
            desc = pl_module.all_gather(desc).flatten(0, 1)
            idx = pl_module.all_gather(idx).flatten(0)
            branches = {k: pl_module.all_gather(v).flatten(0, 1) for k, v in branches.items()}
            if polar is not None:
                polar = pl_module.all_gather(polar.to(pl_module.device)).flatten(0, 1).cpu()
        desc = desc.float().cpu().numpy()
        idx = idx.cpu().numpy()
        uniq, first = np.unique(idx, return_index=True)  # DistributedSampler pads with repeats
        if polar is not None and not np.array_equal(first, np.arange(len(polar))):  # no copy when nothing repeats
            polar = polar[torch.from_numpy(first)]
        branches = {k: v.float().cpu().numpy()[first] for k, v in branches.items()}
        return uniq, desc[first], polar, branches

    def _finish(self, trainer, pl_module, stage: str, dataset) -> None:
        t0 = time.perf_counter()
        idx, desc, polar, branches = self._gathered(pl_module)
        self._reset()
        revisit = float(
            self.revisit_radius
            if self.revisit_radius is not None
            else getattr(trainer.datamodule, "revisit_radius", 2.0)
        )
        evals = evaluate_split(
            dataset.split,
            idx,
            desc,
            polar=polar if polar is not None and len(polar) == len(idx) else None,
            branches=branches,
            n_values=self.n_values,
            radii=self.radii,
            revisit_radius=revisit,
            top_k=self.csv_top_k,
            stage=stage,
        )
        if not evals:
            return
        metrics = flat_metrics(stage, evals)
        pl_module.log_dict({k: float(v) for k, v in metrics.items() if not math.isnan(v)}, sync_dist=False)
        self.results[stage] = metrics
        self.evaluations[stage] = evals
        log.info(
            "%s recall (%.1fs): %s",
            stage,
            time.perf_counter() - t0,
            "; ".join(
                f"{name}: R@1 {ev.result.counts['R@1'][0]}/{ev.result.counts['R@1'][1]}" for name, ev in evals.items()
            ),
        )
        if trainer.is_global_zero:
            main = next(iter(evals.values()))
            top1 = main.db_index[main.result.queries["top_k"][:, 0]]
            self._image_grid(trainer, stage, dataset, main.query_index, top1, main.result.queries["top1_correct"])

    def _image_grid(self, trainer, stage, dataset, qs, top1, correct) -> None:
        if self.grid_queries <= 0:
            return
        from lightning.pytorch.loggers import TensorBoardLogger

        loggers = [lg for lg in trainer.loggers if isinstance(lg, TensorBoardLogger)]
        if not loggers:
            return
        import cv2
        from torchvision.utils import make_grid

        sel = np.linspace(0, len(qs) - 1, min(self.grid_queries, len(qs))).round().astype(int)
        rows = []
        for r in sel:
            a = dataset.preview_image(int(qs[r]))
            b = dataset.preview_image(int(top1[r]))
            scale = min(1.0, 512.0 / a.shape[1])
            if scale < 1:
                a = cv2.resize(a, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
                b = cv2.resize(b, (a.shape[1], a.shape[0]), interpolation=cv2.INTER_AREA)
            colour = (0, 200, 0) if correct[r] else (220, 0, 0)
            b = cv2.copyMakeBorder(b, 3, 3, 3, 3, cv2.BORDER_CONSTANT, value=colour)
            a = cv2.copyMakeBorder(a, 3, 3, 3, 3, cv2.BORDER_CONSTANT, value=(255, 255, 255))
            rows += [torch.from_numpy(a).permute(2, 0, 1), torch.from_numpy(b).permute(2, 0, 1)]
        grid = make_grid(rows, nrow=2, padding=2)
        for lg in loggers:
            lg.experiment.add_image(f"{stage}/query_top1", grid, global_step=trainer.global_step)


class DataWaitMonitor(Callback):
    """Share of training time spent waiting for data: wait = time from the end of one step to the start
    of the next (the loader's ``next``), step = start to end of ``training_step`` + backward + optimizer.
    The first batch of every epoch (worker start-up) is reported separately. Logs
    ``train/data_wait_share`` per epoch and writes ``data_wait.json`` at the end of fit."""

    def __init__(self, output_dir: str | None = None):
        self.output_dir = output_dir
        self.wait = self.compute = 0.0
        self.first_wait = []
        self._last_end = None
        self._start = None
        self._epoch_first = True
        self._ep_wait = self._ep_compute = 0.0  # also for a mid-epoch resume, which skips on_train_epoch_start
        self.history = []

    def on_train_epoch_start(self, trainer, pl_module) -> None:
        self._last_end = time.perf_counter()
        self._epoch_first = True
        self._ep_wait = self._ep_compute = 0.0

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        now = time.perf_counter()
        w = now - (self._last_end or now)
        if self._epoch_first:
            self.first_wait.append(w)
            self._epoch_first = False
        else:
            self._ep_wait += w
        self._start = now

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        now = time.perf_counter()
        self._ep_compute += now - self._start
        self._last_end = now

    def on_train_epoch_end(self, trainer, pl_module) -> None:
        tot = self._ep_wait + self._ep_compute
        share = self._ep_wait / tot if tot > 0 else 0.0
        self.wait += self._ep_wait
        self.compute += self._ep_compute
        self.history.append(
            {"epoch": trainer.current_epoch, "wait_s": self._ep_wait, "step_s": self._ep_compute, "share": share}
        )
        pl_module.log("train/data_wait_share", share, on_epoch=True, on_step=False)

    @property
    def share(self) -> float:
        tot = self.wait + self.compute
        return self.wait / tot if tot > 0 else 0.0

    def on_fit_end(self, trainer, pl_module) -> None:
        if not trainer.is_global_zero:
            return
        out = Path(self.output_dir or trainer.default_root_dir)
        out.mkdir(parents=True, exist_ok=True)
        summary = {
            "data_wait_share": self.share,
            "wait_s": self.wait,
            "step_s": self.compute,
            "first_batch_wait_s": self.first_wait,
            "epochs": self.history,
        }
        atomic_write_text(out / "data_wait.json", json.dumps(summary, indent=1))
        log.info(
            "data waiting: %.1f%% of step time (%.1fs of %.1fs; first batches %s s)",
            100 * self.share,
            self.wait,
            self.wait + self.compute,
            [round(w, 2) for w in self.first_wait],
        )


__all__ = ["RecallCallback", "DataWaitMonitor"]
