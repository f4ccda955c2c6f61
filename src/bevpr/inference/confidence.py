"""Confidence of a localization: a logistic model over match-quality features, calibrated on val.

Features of one query (:func:`features`), all from the localization result:

- ``peak``: the chosen candidate's BEV phase-correlation peak (1: the BEVs agree up to the pose);
- ``sharpness``: its peak-to-sidelobe ratio;
- ``peak_ratio``: log of that peak over the best other candidate's (re-ranking margin);
- ``yaw_ratio``: log of the chosen yaw hypothesis' peak over the other hypothesis' (heading ambiguity);
- ``distance``: the chosen candidate's descriptor distance;
- ``margin``: descriptor distance of the best *other place* (a candidate whose pose estimate is more
  than ``agree_radius`` away) minus the chosen one's;
- ``agreement``: share of the other candidates whose pose estimates agree (within ``agree_radius``).

Without metric poses (panorama models) only the descriptor features exist. The model
``p = sigmoid(w . standardized(features) + b)`` is fitted by L2-regularized maximum likelihood
(scipy L-BFGS) on queries labelled "within 2 m and 5 degrees" (the success thresholds); its output is a
calibrated probability on the calibration set's distribution.

A calibration region where every query succeeds (a strong model on an easy val region) has no failure
to learn from; :func:`calibrate` then adds, per query, the answer a wrong re-ranking would have given
(its best candidate at another place, :func:`alternative_results`), labelled by the same ground truth,
and says so in the model's ``meta``: the scores then rank answers, their probabilities are those of that
mixed set.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bevpr.data.format import atomic_write_bytes
from bevpr.inference.errors import LocalizeError

POSE_FEATURES = ("peak", "sharpness", "peak_ratio", "yaw_ratio", "distance", "margin", "agreement")
DESCRIPTOR_FEATURES = ("distance", "margin")


def features(results: Sequence, names: Sequence[str] = POSE_FEATURES, agree_radius: float = 2.0) -> np.ndarray:
    """(M, F) feature matrix of localization results (columns in the order of ``names``)."""
    M = len(results)
    out = np.zeros((M, len(names)), np.float64)
    for i, r in enumerate(results):  # per result: k <= a few dozen candidates, small arrays
        c, j, d = r.candidates, int(r.map_rank), np.asarray(r.distances, np.float64)
        f: dict[str, float] = {}
        if c is not None:
            xy = np.stack([c["x"], c["y"]], -1)
            far = np.linalg.norm(xy - xy[j], axis=1) > agree_radius
            others = np.delete(c["peak"], j)
            f["peak"] = float(c["peak"][j])
            f["sharpness"] = float(c["sharpness"][j])
            f["peak_ratio"] = float(np.log(max(c["peak"][j], 1e-6) / max(others.max(), 1e-6))) if len(others) else 0.0
            f["yaw_ratio"] = float(np.log(max(c["yaw_ratio"][j], 1e-6)))
            f["agreement"] = float((~far).sum() - 1) / max(len(far) - 1, 1)
        else:
            far = np.arange(len(d)) != j
        f["distance"] = float(d[j])
        f["margin"] = float(d[far].min() - d[j]) if far.any() else float(d.max() - d[j])
        missing = [n for n in names if n not in f]
        if missing:
            raise LocalizeError(f"confidence features {missing} need metric poses (a BEV model with pose estimation)")
        out[i] = [f[n] for n in names]
    return out


@dataclass
class ConfidenceModel:
    """Logistic model over standardized features (see the module docstring)."""

    names: tuple[str, ...]
    mean: np.ndarray
    scale: np.ndarray
    weights: np.ndarray
    bias: float
    agree_radius: float = 2.0
    meta: dict | None = None

    @classmethod
    def fit(
        cls,
        results: Sequence,
        correct: np.ndarray,
        names: Sequence[str] | None = None,
        l2: float = 1e-2,
        agree_radius: float = 2.0,
    ) -> ConfidenceModel:
        """Fit on results labelled ``correct`` (M,) bool; ``names`` default: every available feature."""
        from scipy.optimize import minimize

        if names is None:
            names = POSE_FEATURES if results and results[0].candidates is not None else DESCRIPTOR_FEATURES
        X = features(results, names, agree_radius)
        y = np.asarray(correct, np.float64)
        if len(y) != len(X) or len(np.unique(y)) < 2:
            raise LocalizeError(
                f"confidence calibration needs both successes and failures: {int(y.sum())} of {len(y)} queries succeed"
            )
        mean, scale = X.mean(0), X.std(0) + 1e-9
        Z = (X - mean) / scale

        def nll(theta):
            w, b = theta[:-1], theta[-1]
            s = Z @ w + b
            loss = np.sum(np.logaddexp(0.0, s) - y * s) / len(y) + 0.5 * l2 * (w @ w)
            p = 1.0 / (1.0 + np.exp(-s))
            grad = np.append(Z.T @ (p - y) / len(y) + l2 * w, np.mean(p - y))
            return loss, grad

        res = minimize(nll, np.zeros(Z.shape[1] + 1), jac=True, method="L-BFGS-B")
        meta = {"calibration_queries": int(len(y)), "calibration_successes": int(y.sum()), "l2": l2}
        return cls(tuple(names), mean, scale, res.x[:-1], float(res.x[-1]), agree_radius, meta)

    def predict(self, results: Sequence) -> np.ndarray:
        """(M,) probabilities in [0, 1]."""
        Z = (features(results, self.names, self.agree_radius) - self.mean) / self.scale
        return 1.0 / (1.0 + np.exp(-(Z @ self.weights + self.bias)))

    def save(self, path: str | Path) -> Path:
        d = {
            "names": list(self.names),
            "mean": self.mean.tolist(),
            "scale": self.scale.tolist(),
            "weights": self.weights.tolist(),
            "bias": self.bias,
            "agree_radius": self.agree_radius,
            "meta": self.meta or {},
        }
        atomic_write_bytes(Path(path), json.dumps(d, indent=1).encode())
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> ConfidenceModel:
        p = Path(path)
        try:
            d = json.loads(p.read_text())
            names = tuple(d["names"])
            arrays = [np.asarray(d[k], np.float64) for k in ("mean", "scale", "weights")]
        except (OSError, ValueError, KeyError) as e:
            raise LocalizeError(
                f"confidence model {p}: cannot be read ({type(e).__name__}: {e}); expected the json "
                "that ConfidenceModel.save writes (names, mean, scale, weights, bias)"
            ) from e
        if any(len(a) != len(names) for a in arrays):
            raise LocalizeError(f"confidence model {p}: 'mean', 'scale', 'weights' must each have {len(names)} entries")
        return cls(names, *arrays, float(d.get("bias", 0.0)), float(d.get("agree_radius", 2.0)), d.get("meta"))


def alternative_results(results: Sequence, agree_radius: float = 2.0) -> tuple[list, np.ndarray]:
    """Copies of pose results answering with their best other place: the highest-peak candidate whose
    pose lies more than ``agree_radius`` metres from the chosen one's -> (copies, index (A,) of the
    result each comes from). Results without metric candidates or without such a candidate give none."""
    alts, src = [], []
    for i, r in enumerate(results):  # per result: k <= a few dozen candidates
        c = r.candidates
        if c is None:
            continue
        j = int(r.map_rank)
        far = np.hypot(c["x"] - c["x"][j], c["y"] - c["y"][j]) > agree_radius
        if not far.any():
            continue
        a = int(np.argmax(np.where(far, c["peak"], -np.inf)))
        alt = copy.copy(r)
        alt.map_rank, alt.position = a, (float(c["x"][a]), float(c["y"][a]))
        alt.heading, alt.relative_yaw = float(c["yaw"][a]), float(c["relative_yaw"][a])
        alts.append(alt)
        src.append(i)
    return alts, np.asarray(src, np.int64)


def calibrate(
    results: Sequence,
    xy: np.ndarray,
    yaw: np.ndarray,
    radius: float = 2.0,
    max_heading_deg: float = 5.0,
    agree_radius: float = 2.0,
) -> ConfidenceModel:
    """:meth:`ConfidenceModel.fit` on calibration results with ground truth ``xy`` (M, 2) metres and
    ``yaw`` (M,) radians, success = within ``radius`` and ``max_heading_deg``; when every result
    succeeds, the :func:`alternative_results` are added (``meta["alternatives_added"]``)."""
    from bevpr.evaluation.localization import errors, success

    ok = success(*errors(results, xy, yaw), radius, max_heading_deg)
    added = 0
    if len(ok) and ok.all():
        alts, src = alternative_results(results, agree_radius)
        if len(alts):
            alt_ok = success(*errors(alts, np.asarray(xy)[src], np.asarray(yaw)[src]), radius, max_heading_deg)
            results, ok, added = list(results) + alts, np.concatenate([ok, alt_ok]), len(alts)
    model = ConfidenceModel.fit(results, ok, agree_radius=agree_radius)
    model.meta["alternatives_added"] = added
    return model
