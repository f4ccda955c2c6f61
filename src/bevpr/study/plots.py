"""A study's figure (``NAME.png``): recall with its 95% intervals per arm, in the study's layout.

- ``bars``: R@1 per arm for each table entry (evaluation:session);
- ``faults``: R@1 vs fault size, one panel per fault family, one line per arm (seeds x draws pooled);
- ``radius``: R@5 vs revisit radius, one curve per arm (seed mean; Wilson band of the pooled count);
- ``matrix``: mean R@1 of each arm (rows) on each table entry (columns), e.g. train rig x test rig.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bevpr.study.analysis import recall_metric, side_hits
from bevpr.study.spec import Study


def _err(m: dict) -> tuple[float, float]:
    lo, hi = m["block"]
    return 100 * (m["value"] - lo), 100 * (hi - m["value"])


def plot_study(study: Study, doc: dict, index: dict, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not doc["rows"]:
        return None
    if study.plot == "faults":
        fig = _faults(plt, study, index)
    elif study.plot == "radius" and doc.get("radius"):
        fig = _radius(plt, doc)
    elif study.plot == "matrix":
        fig = _matrix(plt, study, doc)
    else:
        fig = _bars(plt, study, doc)
    fig.suptitle(study.title, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def _bars(plt, study: Study, doc: dict):
    entries = [f"{ev}:{s}" for ev, s in study.table]
    arms = list(study.arms)
    fig, ax = plt.subplots(figsize=(max(5, 1.2 * len(entries) * len(arms) / 2 + 2), 3.5))
    w = 0.8 / max(1, len(arms))
    for j, arm in enumerate(arms):
        xs, ys, lo, hi = [], [], [], []
        for i, e in enumerate(entries):
            r = next(
                (r for r in doc["rows"] if r["label"] == arm and f"{r['extra']['evaluation']}:{r['session']}" == e),
                None,
            )
            if r is None:
                continue
            m = r["metrics"]["R@1"]
            xs.append(i + (j - (len(arms) - 1) / 2) * w)
            ys.append(100 * m["value"])
            a, b = _err(m)
            lo.append(a)
            hi.append(b)
        ax.bar(xs, ys, w, yerr=[lo, hi], capsize=3, label=arm)
    ax.set_xticks(range(len(entries)), entries, fontsize=7, rotation=20)
    ax.set_ylabel("R@1 (%), 95% block bootstrap")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=7)
    return fig


def _faults(plt, study: Study, index: dict):
    levels = next((e.levels for e in study.evaluations.values() if e.levels), {})
    zero = str(study.raw.get("fault_draws", {}).get("zero", "test:query"))
    z_ev, _, z_s = zero.partition(":")
    families = list(dict.fromkeys(f for f, _ in levels.values()))
    units = study.raw.get("fault_draws", {}).get("units", {})
    fig, axes = plt.subplots(1, len(families), figsize=(4 * len(families), 3.4), squeeze=False)
    for ax, fam in zip(axes[0], families):
        points = sorted((lv, s) for s, (f, lv) in levels.items() if f == fam)
        for arm in study.arms:
            xs, ys, lo, hi = [], [], [], []
            for lv, (ev, s) in [(0.0, (z_ev, z_s)), *[(lv, ("fault_d*", s)) for lv, s in points]]:
                sh = side_hits(study, index, arm, ev, s, 1)
                if sh is None:
                    continue
                m = recall_metric(sh)
                a, b = _err(m)
                xs.append(lv)
                ys.append(100 * m["value"])
                lo.append(a)
                hi.append(b)
            if xs:
                ax.errorbar(xs, ys, yerr=[lo, hi], marker="o", capsize=3, label=arm)
        ax.set_xlabel(f"{fam} ({units[fam]})" if units.get(fam) else fam)
        ax.set_ylabel("R@1 (%), 95% place bootstrap")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    return fig


def _radius(plt, doc: dict):
    fig, ax = plt.subplots(figsize=(5, 3.5))
    for arm, per in doc["radius"].items():
        r = np.array([p["radius_m"] for p in per[0]["curve"]])
        k = np.array([[p["k"] for p in s["curve"]] for s in per], dtype=float)
        n = np.array([[p["n"] for p in s["curve"]] for s in per], dtype=float)
        ax.plot(r, 100 * (k / np.maximum(n, 1)).mean(0), marker="o", label=f"{arm} ({len(per)} seeds)")
    ax.set_xlabel("revisit radius (m)")
    ax.set_ylabel("R@5 (%)")
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _matrix(plt, study: Study, doc: dict):
    entries = [f"{ev}:{s}" for ev, s in study.table]
    arms = list(study.arms)
    m = np.full((len(arms), len(entries)), np.nan)
    for r in doc["rows"]:
        e = f"{r['extra']['evaluation']}:{r['session']}"
        if r["label"] in arms and e in entries:
            m[arms.index(r["label"]), entries.index(e)] = 100 * r["metrics"]["R@1"]["value"]
    fig, ax = plt.subplots(figsize=(1.6 * len(entries) + 3, 0.5 * len(arms) + 2))
    im = ax.imshow(m, vmin=0, vmax=100, cmap="viridis")
    for i in range(len(arms)):
        for j in range(len(entries)):
            if np.isfinite(m[i, j]):
                ax.text(j, i, f"{m[i, j]:.1f}", ha="center", va="center", color="w", fontsize=8)
    ax.set_xticks(range(len(entries)), entries, fontsize=7, rotation=20)
    ax.set_yticks(range(len(arms)), arms, fontsize=7)
    fig.colorbar(im, ax=ax, label="R@1 (%)")
    return fig
