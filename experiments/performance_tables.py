"""Regenerate the tables of docs/performance.md from the committed results files.

Each table sits between ``<!-- perf: NAME -->`` and ``<!-- /perf -->``; NAME is one of
``train_step`` (experiments/results/train_step_{before,after}.json), ``bench_bev``
(experiments/results/bench_bev_precision.json), ``backbone_budget``
(experiments/results/backbone_budget.summary.json), ``precision_agreement``
(experiments/results/precision_agreement.json), ``cpu_allocator`` (experiments/results/cpu_allocator.json and
cpu_allocator_train.json), ``train_step_round3`` (train_step_round3_{before,after}.json), ``bench_bev_round3``
(bench_bev_round3_{before,after}.json), ``make_train_ab`` (make_train_ab.json and make_train_ab_seed*.json),
``speed_probe`` (speed_probe_*.json), ``precision_ab`` (precision_ab_quality.json and the runs archived under
runs/precision_ab), ``allocator_test_phase`` (runs/allocator_test_phase/*/summary.json), ``train_step_round4``
(runs/train_step_round4/<run>_<variant>.json), ``bench_polar_yaw`` (bench_polar_yaw.json), ``make_train_round4``
(make_train_ab_round4.json), ``make_train_round4_family23`` and ``make_train_round4_vanilla_fusion``
(make_train_ab_round4_<that>.json), ``bench_polar_yaw_family25`` (bench_polar_yaw_family25.json), ``bench_bev_round4``
(bench_bev_round4_{before,after}.json). A missing results file renders as a line saying so.

    python experiments/performance_tables.py [docs/performance.md] [--check]
"""

from __future__ import annotations

import argparse
import json
import re
import statistics
import sys
from pathlib import Path

from bevpr.data.files import atomic_write_text

ROOT = Path(__file__).resolve().parents[1]
RES = ROOT / "experiments" / "results"
BLOCK = re.compile(r"(<!-- perf: (?P<name>\w+) -->\n)(?P<body>.*?)(<!-- /perf -->)", re.S)
AMX_GEMM_BF16_OVER_FP32 = 8.5  # issue 10's measurement on its AMX-BF16 CPU (2048^3: 1,830 vs 216 GFLOP/s)
STAGES = ("backbone", "encoder", "polar", "fusion", "aggregator", "mining", "yaw", "backward", "optimizer", "step")


def _json_or(path: Path, default):
    """The parsed JSON of ``path``, or ``default`` where there is no such file."""
    return json.loads(path.read_text()) if path.is_file() else default


def _load(name: str) -> dict | None:
    return _json_or(RES / name, None)


def _ms(v) -> str:
    return "" if v is None else f"{1e3 * v:.0f}"


def train_step(labels: tuple[str, str] = ("before", "after")) -> str:
    lines = []
    for label in labels:
        doc = _load(f"train_step_{label}.json")
        if doc is None:
            lines.append(f"(no experiments/results/train_step_{label}.json)\n")
            continue
        m = doc["machine"]
        cpu = (
            f"{m['cpu_model']}, {m['cpu_bf16'].removeprefix('the CPU has ')}"
            if "cpu_model" in m
            else "CPU model not recorded"
        )
        lines.append(f"**{label}** ({doc.get('label', '')}; commit {doc['commit']}; {cpu}; {m['threads']} threads; load average "
                     f"{m['load_average_start'][0]:.1f} -> {m['load_average_end'][0]:.1f}). CPU ms per stage "
                     f"(process CPU time, median), then wall ms of the manual step and of a step inside Trainer.fit:\n")  # fmt: skip
        merged_yaw = all(r["cpu_s"]["yaw"] == 0 for r in doc["results"].values())
        if merged_yaw:  # runs before the bench timed YawHead.pair_logits: mining holds mining + yaw
            lines.append(
                "(this run could not separate the yaw head: its `mining` column is mining + yaw, `yaw` is blank)\n"
            )
        lines.append("| model/precision | data | " + " | ".join(STAGES) + " | step wall | Lightning step wall |")
        lines.append("|---" * (len(STAGES) + 4) + "|")
        for key, r in doc["results"].items():
            cells = [_ms(r["data_cpu_s"])] + [
                _ms(r["cpu_s"][s]) if not (merged_yaw and s == "yaw") else "" for s in STAGES
            ]
            cells += [_ms(r["wall_s"]["step"]), _ms(r.get("lightning_step_s"))]
            lines.append(f"| {key} | " + " | ".join(cells) + " |")
        for mname, rr in doc.get("ratios", {}).items():
            lines.append(f"\n{label}, {mname}: " + ", ".join(f"{k} = {v:.2f}" for k, v in rr.items()))
        lines.append("")
    b, a = _load(f"train_step_{labels[0]}.json"), _load(f"train_step_{labels[1]}.json")
    if a and b:
        lines.append(
            f"{labels[1]} / {labels[0]} (CPU time of the manual step, same model and precision; two separate processes "
            "at different load averages, not interleaved: indicative only):\n"
        )
        for key in a["results"]:
            if key in b["results"]:
                ra, rb = a["results"][key]["cpu_s"]["step"], b["results"][key]["cpu_s"]["step"]
                lines.append(f"- {key}: {ra / rb:.2f}")
        base = b["results"].get("deformable/32-true")
        new = a["results"].get("deformable/bf16-mixed")
        if base and new:
            lines.append(f"- default model, new bf16-mixed step / old fp32 step (CPU time): "
                         f"{new['cpu_s']['step'] / base['cpu_s']['step']:.2f}")  # fmt: skip
    return "\n".join(lines) + "\n"


def bench_bev(name: str = "bench_bev_precision.json") -> str:
    doc = _load(name)
    if doc is None:
        return f"(no experiments/results/{name})\n"
    m = doc["machine"]
    head = [f"`{doc['command']}`, commit {doc['commit']}, CPU {doc['cpu']}: "] if "command" in doc else []
    out = [*head, f"default precision on this machine: {m.get('default_precision')} ({m.get('why', '')}); {m['threads']} "
           f"threads; load average at start {m['load_average_start'][0]:.1f}"
           + (f", at end {m['load_average_end'][0]:.1f}" if "load_average_end" in m else " (run stopped after the settings shown)")
           + "\n",
           "| setting | encoder/precision | features ms | BEV ms | aggregation ms | total ms | total CPU ms | places/s | BEV peak MB |",
           "|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, s in doc["settings"].items():
        for enc, r in s["results"].get("encoders", {}).items():
            peak = r.get("bev_peak_bytes")
            out.append(f"| {name} | {enc} | {_ms(r['image_features_s'])} | {_ms(r['bev_s'])} | "
                       f"{1e3 * r['aggregation_s']:.1f} | {_ms(r['total_s'])} | {_ms(r['cpu_s']['total'])} | {r.get('places_per_s', 0):.2f} | "
                       f"{'' if peak is None else f'{peak / 2**20:.1f}'} |")  # fmt: skip
    out.append("")
    for name, s in doc["settings"].items():
        rr = s["results"].get("ratios", {})
        if rr:
            out.append(f"- {name}: " + ", ".join(f"{k} = {v:.3f}" for k, v in rr.items()))
    for name, t in doc.get("targets", {}).items():
        out.append(f"- {name} targets: " + ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in t.items()))
    return "\n".join(out) + "\n"


def backbone_budget() -> str:
    doc = _load("backbone_budget.summary.json")
    if doc is None:
        return "(no experiments/results/backbone_budget.summary.json: the study has not run yet)\n"
    a, b = doc["a"], doc["b"]
    out = [f"| seed | {a} val R@1 | {b} val R@1 | only {a} | only {b} | McNemar p |", "|---|---|---|---|---|---|"]
    for r in doc["per_seed_mcnemar"]:
        out.append(
            f"| {r['seed']} | {r[f'{a}_R@1']} | {r[f'{b}_R@1']} | {r['a_only']} | {r['b_only']} | {r['p']:.3g} |"
        )
    for name, s in doc["sides"].items():
        out.append(f"\n{name}: {s['runs']} run(s), pooled val R@1 {s['R@1_pooled']}")
    runs = RES / "backbone_budget.jsonl"
    if runs.is_file():
        rows = [json.loads(line) for line in runs.read_text().splitlines() if line.strip()]
        walls = ", ".join(f"{r['backbone']} seed {r['seed']} {r['train_wall_s']:.0f} s" for r in rows)
        out.append(f"\nEvery run: `trainer.max_time={rows[0]['max_time']}`, {rows[0]['precision']}, commit(s) "
                   f"{', '.join(sorted({r['commit'] for r in rows}))}; training wall time (to the end of fit): {walls}.")  # fmt: skip
    return "\n".join(out) + "\n"


def precision_agreement() -> str:
    doc = _load("precision_agreement.json")
    if doc is None:
        return "(no experiments/results/precision_agreement.json)\n"
    d = doc["descriptor_l2_difference"]
    s, m = doc["same_top1_all"], doc["margin_gt_10x_tol"]
    return (f"Checkpoint `{doc['checkpoint']}` (trained in {doc['trained_precision']}), {doc['places']} val places: "
            f"||d_bf16 - d_fp32|| max {d['max']:.4f}, p99 {d['p99']:.4f}, median {d['median']:.4f} (tolerance = the max). "
            f"Same top-1 over all {s['n']} queries: {s['k']}/{s['n']}; over the {m['n']} queries whose fp32 "
            f"top-1/top-2 margin exceeds 10x the tolerance: {m['same_top1']}/{m['n']}. val R@1 fp32 "
            f"{doc['val_R@1_fp32']['k']}/{doc['val_R@1_fp32']['n']}, bf16 {doc['val_R@1_bf16']['k']}/"
            f"{doc['val_R@1_bf16']['n']} (commit {doc['commit']}).\n")  # fmt: skip


ALLOC_ROWS = (  # (key in the medians, label, format)
    ("step_wall_s", "training step, wall s (median of the child's steps)", "{:.3f}"),
    ("step_cpu_s", "training step, CPU s", "{:.3f}"),
    ("backward_cpu_s", "backward, CPU s", "{:.3f}"),
    ("wall_s", "whole child process, wall s", "{:.1f}"),
    ("user_s", "whole child process, user CPU s", "{:.1f}"),
    ("sys_s", "whole child process, system CPU s", "{:.1f}"),
    ("minor_faults", "minor page faults", "{:,.0f}"),
    ("max_rss_mb", "peak resident memory, MB", "{:,.0f}"),
)


def cpu_allocator() -> str:
    out = []
    for name, what in (("cpu_allocator.json", "step"), ("cpu_allocator_train.json", "train")):
        doc = _load(name)
        if doc is None or what not in doc:
            out.append(f"(no `{what}` measurement in experiments/results/{name} yet)\n")
            continue
        part = doc[what]
        cpu = f" ({doc['cpu']['model']}: {doc['cpu']['bf16']})" if "cpu" in doc else ""
        n = sum(c["mode"] == "system" for c in part["children"])
        title = (
            "the default model's training step (bench_train_step.py, deformable, bf16-mixed; the fp32 column 32-true)"
            if what == "step"
            else "the whole default training (`python -m bevpr.train`, world cached: what `make train` runs)"
        )
        out.append(
            f"**{title}**: {n} child process(es) per column, alternating; command `{doc['command']}`, "
            f"commit {doc['commit']}, {doc['cpu_count']} cores{cpu}, load average "
            f"{doc['load_average_start'][0]:.1f} -> {doc['load_average_end'][0]:.1f}. Medians per side:\n"
        )
        base = any("system-32-true" in m for m in part["medians"].values())
        head = "| | system | reuse | reuse / system |" + (
            " fp32, system | reuse (bf16) / fp32, system |" if base else ""
        )
        out += [head, "|---|---|---|---|" + ("---|---|" if base else "")]
        for key, label, fmt in ALLOC_ROWS:
            m = part["medians"].get(key)
            if m is None or m["system"] is None:
                continue
            ratio = "" if m["reuse_over_system"] is None else f"{m['reuse_over_system']:.2f}"
            row = f"| {label} | {fmt.format(m['system'])} | {fmt.format(m['reuse'])} | {ratio} |"
            if base:
                r32 = m.get("reuse_over_system_32_true")
                row += f" {fmt.format(m['system-32-true'])} | {'' if r32 is None else f'{r32:.2f}'} |"
            out.append(row)
        r1 = [f"{c['mode']} {c['test_R@1']['k']}/{c['test_R@1']['n']}" for c in part["children"]
              if isinstance(c.get("test_R@1"), dict) and "k" in c["test_R@1"]]  # fmt: skip
        if r1:
            out.append(f"\nTest R@1 of each trained model (same seed, same config but the allocator): {', '.join(r1)}.")
        out.append("")
    return "\n".join(out)


def _min_s(seconds: float) -> str:
    return f"{int(seconds // 60)} min {round(seconds % 60):.0f} s"


def _make_train_file(doc: dict) -> list[str]:
    m, c = doc["machine"], doc["commits"]
    out = [f"`python experiments/{doc['command']}`: baseline {c['baseline']}, this tree {c['this']}; CPU {m['cpu']}, "
           f"{m['cores']} cores, load average {m['load_average_start'][0]:.1f} -> {m['load_average_end'][0]:.1f}; "
           "children in the order run:\n",
           "| pair | side | commit | wall s | start-up s | fit s | test s | user CPU s | system CPU s | peak RSS MB | test R@1 |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in doc["children"]:
        r1 = ", ".join(r.get("test_R@1", {}).values())
        out.append(f"| {r['pair']} | {r['side']} | {c[r['side']]} | {r['wall_s']:.1f} | {r.get('startup_s', 0):.1f} | "
                   f"{r.get('fit_s', 0):.1f} | {r.get('test_s', 0):.1f} | {r['user_s']:.0f} | {r['system_s']:.0f} | "
                   f"{r['peak_rss_mb']:,.0f} | {r1} |")  # fmt: skip
    return out


def _complete_pairs(doc: dict) -> list[dict[str, float]]:
    """Per pair of a make-train A/B file that has both children, in pair order: {side: wall seconds}."""
    pairs = []
    for k in sorted({r["pair"] for r in doc["children"]}):
        side = {r["side"]: r["wall_s"] for r in doc["children"] if r["pair"] == k}
        if len(side) == 2:
            pairs.append(side)
    return pairs


def make_train_ab() -> str:
    """make_train_ab.json (seed 0) and make_train_ab_seed*.json: per file its children, then every pair's ratio."""
    names = ["make_train_ab.json"] + sorted(p.name for p in RES.glob("make_train_ab_seed*.json"))
    docs = [(n, d) for n in names if (d := _load(n)) is not None]
    if not docs:
        return "(no experiments/results/make_train_ab.json)\n"
    out, ratios, walls = [], [], {"baseline": [], "this": []}
    for name, doc in docs:
        out += [f"`{name}`:", "", *_make_train_file(doc), ""]
        for side in _complete_pairs(doc):
            ratios.append(side["this"] / side["baseline"])
            for sd in walls:
                walls[sd].append(side[sd])
    if ratios:
        out.append(f"Over all {len(ratios)} pairs: this / baseline wall per pair "
                   + ", ".join(f"{r:.2f}" for r in ratios) + f" (median {statistics.median(ratios):.2f}); median wall "
                   f"baseline {statistics.median(walls['baseline']):.1f} s ({_min_s(statistics.median(walls['baseline']))}), "
                   f"this tree {statistics.median(walls['this']):.1f} s ({_min_s(statistics.median(walls['this']))}).")  # fmt: skip
    return "\n".join(out) + "\n"


def make_train_round4(name: str = "make_train_ab_round4.json") -> str:
    """One make-train A/B file of the fourth round alone (its own baseline and CPU): its children, then every
    complete pair's this / baseline wall."""
    doc = _load(name)
    if doc is None:
        return f"(no experiments/results/{name})\n"
    out = _make_train_file(doc)
    ratios = [side["this"] / side["baseline"] for side in _complete_pairs(doc)]
    if ratios:
        out.append(f"\nthis / baseline wall per pair: {', '.join(f'{r:.2f}' for r in ratios)}"
                   + (f" (median {statistics.median(ratios):.2f})." if len(ratios) > 1 else "."))  # fmt: skip
    else:
        out.append("\nNo complete pair.")
    return "\n".join(out) + "\n"


def speed_probe() -> str:
    """speed_probe_*.json (``python -m bevpr.speed_probe --out ...``): per file the probes and their medians."""
    out, ratio_by_cpu = [], {}
    for path in sorted(RES.glob("speed_probe_*.json")):
        doc = json.loads(path.read_text())
        probes = doc["probes"]
        p0 = probes[0]
        med = {k: statistics.median(p[k] for p in probes) for k in ("fp32_gflops", "bf16_gflops", "bf16_over_fp32")}
        ratio_by_cpu[p0["cpu"]] = med["bf16_over_fp32"]
        out.append(f"`{path.name}` ({p0['cpu']}, {p0['bf16_path'].removeprefix('the CPU has ')}; {p0['threads']} threads, "
                   f"{p0['size']}^3 products, {p0['time'][:16]}; `{doc['command']}`): "
                   f"{len(probes)} probes in a row, fp32 " + ", ".join(f"{p['fp32_gflops']:.0f}" for p in probes)
                   + " GFLOP/s, bf16 " + ", ".join(f"{p['bf16_gflops']:.0f}" for p in probes)
                   + " GFLOP/s, bf16/fp32 " + ", ".join(f"{p['bf16_over_fp32']:.1f}" for p in probes)
                   + f"; medians {med['fp32_gflops']:.0f}, {med['bf16_gflops']:.0f} GFLOP/s, {med['bf16_over_fp32']:.1f}x.")  # fmt: skip
    step = _load("train_step_round3_after.json")
    cpu = step["machine"].get("cpu_model") if step else None
    if cpu in ratio_by_cpu and "deformable" in step.get("ratios", {}):
        # the model of the text: a share f of the fp32 step gains the GEMM factor s (probed on the step's CPU model)
        r, s, amx = step["ratios"]["deformable"]["bf16_over_fp32_step_wall"], ratio_by_cpu[cpu], AMX_GEMM_BF16_OVER_FP32
        f = (1 - r) / (1 - 1 / s)
        out.append(f"With the deformable step's measured bf16/fp32 {r:.2f} (`train_step_round3_after.json`) and s = {s:.1f}: "
                   f"f = {f:.2f}. The 0.5 target needs f >= {0.5 / (1 - 1 / s):.2f} at s = {s:.1f}, and f >= "
                   f"{0.5 / (1 - 1 / amx):.2f} at the AMX CPU's s = {amx}, where f = {f:.2f} would give {1 - f * (1 - 1 / amx):.2f}.")  # fmt: skip
    return ("\n\n".join(out) if out else "(no experiments/results/speed_probe_*.json)") + "\n"


def _run_time(run: Path) -> dict | None:
    """Wall and CPU (user + system) seconds from a run's time.txt (``/usr/bin/time -f "%e %U %S %M"``)."""
    p = run / "time.txt"
    if not p.is_file():
        return None
    wall, user, system, _rss_kb = p.read_text().split()[-4:]
    return {"wall": float(wall), "cpu": float(user) + float(system)}


def precision_ab() -> str:
    """precision_ab_quality.json (bevpr.compare bf16 fp32) and, per run of runs/precision_ab, its time.txt, GEMM probe
    and curves.json (experiments/training_curves.py)."""
    doc, runs = _load("precision_ab_quality.json"), RES / "runs" / "precision_ab"
    if doc is None or not runs.is_dir():
        return "(no experiments/results/precision_ab_quality.json)\n"
    q = doc["query"]
    lines = ["| seed | bf16 R@1 | fp32 R@1 | bf16 only / fp32 only, exact McNemar p | bf16 wall (CPU) | fp32 wall (CPU) "
             "| bf16 / fp32 wall | GEMM probe before, fp32 GFLOP/s (bf16 run / fp32 run) "
             "| triplet loss per epoch, bf16; fp32 | d(a, p) / d(a, n) of the last epoch, bf16; fp32 |", "|" + "---|" * 10]  # fmt: skip
    ratios = []
    for m in q["mcnemar"]:
        seed = m["seed"]
        side = {}
        for arm in ("bf16", "fp32"):
            run = runs / arm / f"seed{seed}"
            side[arm] = {"summary": json.loads((run / "test_summary.json").read_text())["sessions"]["query"]["R@1"],
                         "time": _run_time(run),
                         "probe": _json_or(run / "probe_before.json", {"probes": [None]})["probes"][0],
                         "curves": _json_or(run / "curves.json", {"epoch_means": {}})["epoch_means"]}  # fmt: skip
        t = {a: side[a]["time"] for a in side}
        ratio = t["bf16"]["wall"] / t["fp32"]["wall"] if t["bf16"] and t["fp32"] else None
        if ratio is not None:
            ratios.append(ratio)
        cell = {a: f"{_min_s(t[a]['wall'])} ({t[a]['cpu']:.0f} s)" if t[a] else "" for a in t}
        c = {a: side[a]["curves"] for a in side}
        loss = "; ".join(", ".join(f"{v:.3f}" for v in c[a].get("train/triplet_loss", [])) for a in ("bf16", "fp32"))
        dist = "; ".join(
            f"{c[a]['train/pos_dist'][-1]:.3f} / {c[a]['train/neg_dist'][-1]:.3f}" if "train/pos_dist" in c[a] else "-"
            for a in ("bf16", "fp32")
        )
        probe = " / ".join(
            f"{side[a]['probe']['fp32_gflops']:.0f}" if side[a]["probe"] else "-" for a in ("bf16", "fp32")
        )
        lines.append(f"| {seed} | {side['bf16']['summary']['k']}/{side['bf16']['summary']['n']} | "
                     f"{side['fp32']['summary']['k']}/{side['fp32']['summary']['n']} | {m['a_only']} / {m['b_only']}, "
                     f"{m['p']:.2g} | {cell['bf16']} | {cell['fp32']} | {'' if ratio is None else f'{ratio:.2f}'} | {probe} | {loss} | {dist} |")  # fmt: skip
    b = q["bootstrap"]
    lines += ["", f"Over {q['a']['runs']} seeds: bf16 {100 * q['a']['mean']:.1f} +- {100 * q['a']['std']:.1f}, fp32 "
              f"{100 * q['b']['mean']:.1f} +- {100 * q['b']['std']:.1f} R@1 (% of {q['a']['n']} test queries, mean +- std over "
              f"seeds); bf16 - fp32 = {100 * b['diff']:+.1f} points [95% paired bootstrap {100 * b['low']:+.1f}, "
              f"{100 * b['high']:+.1f}], p = {b['p']:.2g}."]  # fmt: skip
    if ratios:
        lines[-1] += (
            f" bf16 / fp32 wall of the whole run: median {statistics.median(ratios):.2f} over {len(ratios)} seeds."
        )
    return "\n".join(lines) + "\n"


def allocator_test_phase() -> str:
    """runs/allocator_test_phase/*/summary.json (experiments/sweeps/allocator_test_phase.sh): what bevpr.train does
    to the allocator before its test, per max_polar_mb and mode, with the test phase's time over trim's."""
    runs = RES / "runs" / "allocator_test_phase"
    docs = [json.loads(f.read_text()) for f in sorted(runs.glob("*/summary.json"))]
    if not docs:
        return "(no experiments/results/runs/allocator_test_phase/*/summary.json)\n"
    order = {"trim": 0, "thresholds128k": 1, "keep": 2}

    def cell(d: dict) -> tuple:  # the runs one variant is compared with: same mode, polar budget and repeat
        return d["mode"], d["max_polar_mb"], d.get("repeat", 1)

    docs.sort(key=lambda d: (d["mode"] != "train", *cell(d)[1:], order.get(d["variant"], 9)))
    trim = {cell(d): d["test_phase_s"] for d in docs if d["variant"] == "trim"}
    commits = sorted({d["commit"] for d in docs})
    lines = [f"Vanilla + `fusion=lidar`, seed 0; commit {', '.join(commits)}; one run per row, one at a time.\n",
             "| mode | max_polar_mb | run | before the test | test phase s | over trim | wall s | system CPU s | peak RSS GB "
             "| training steps s | test R@1 |", "|" + "---|" * 11]  # fmt: skip
    for d in docs:
        t = trim.get(cell(d))
        over = f"{d['test_phase_s'] / t:.2f}" if t else ""
        steps = "" if d["train_steps_s"] is None else f"{d['train_steps_s']:.0f}"
        lines.append(f"| {d['mode']} | {d['max_polar_mb']} | {d.get('repeat', 1)} | {d['variant']} | {d['test_phase_s']:.0f} | {over} | "
                     f"{d['wall_s']:.0f} | {d['system_s']:.0f} | {d['peak_rss_gb']:.2f} | {steps} | {d['test_recall']} |")  # fmt: skip
    return "\n".join(lines) + "\n"


ROUND4_DIR = RES / "runs" / "train_step_round4"
ROUND4_STAGES = ("polar", "yaw", "backward", "step")


def train_step_round4() -> str:
    """Interleaved child processes of bench_train_step.py (files ``<run>_<variant>.json``, runs in the order
    A B C C B A A B C): per model, the median over a variant's runs of each stage's CPU ms and of the step's
    wall ms, then each variant's ratio to the baseline of its own triple (runs 1-3, 4-6, 7-9)."""
    runs = sorted(ROUND4_DIR.glob("*_*.json"), key=lambda f: int(f.name.split("_", 1)[0]))
    if not runs:
        return f"(no {ROUND4_DIR.relative_to(ROOT)}/*.json)\n"
    docs = [(int(f.name.split("_", 1)[0]), f.stem.split("_", 1)[1], json.loads(f.read_text())) for f in runs]
    variants = list(dict.fromkeys(v for _, v, _ in docs))
    base = variants[0]
    first = docs[0][2]
    m = first["machine"]
    lines = [f"{len(docs)} processes, one at a time, in the order {' '.join(v for _, v, _ in docs)}; commits "
             + ", ".join(sorted({f"{v} = {d['commit']}" for _, v, d in docs})) + f"; {m['cpu_model']}, "
             f"{m['threads']} threads; GEMM probe {min(d['machine']['speed_probe']['start']['fp32_gflops'] for _, _, d in docs):.0f}-"
             f"{max(d['machine']['speed_probe']['start']['fp32_gflops'] for _, _, d in docs):.0f} GFLOP/s fp32 at the "
             "starts. Medians over each variant's runs; CPU ms per stage, wall ms of the step:\n",
             "| model | variant | " + " | ".join(f"{s} CPU" for s in ROUND4_STAGES) + " | step wall | step wall / "
             f"{base}, per triple |", "|---" * (len(ROUND4_STAGES) + 4) + "|"]  # fmt: skip
    for model in first["results"]:
        for v in variants:
            mine = [(i, d["results"][model]) for i, vv, d in docs if vv == v]
            cells = [_ms(statistics.median(r["cpu_s"][st] for _, r in mine)) for st in ROUND4_STAGES]
            wall = statistics.median(r["wall_s"]["step"] for _, r in mine)
            ratios = []
            for i, r in mine:  # the baseline run of the same triple
                b = [d["results"][model] for j, vv, d in docs if vv == base and (j - 1) // 3 == (i - 1) // 3]
                if b and v != base:
                    ratios.append(r["wall_s"]["step"] / b[0]["wall_s"]["step"])
            rcell = ", ".join(f"{x:.2f}" for x in ratios) if ratios else "-"
            lines.append(f"| {model} | {v} | " + " | ".join(cells) + f" | {_ms(wall)} | {rcell} |")
    return "\n".join(lines) + "\n"


def bench_polar_yaw(name: str = "bench_polar_yaw.json") -> str:
    doc = _load(name)
    if doc is None:
        return f"(no experiments/results/{name})\n"
    m, sh = doc["machine"], doc["shapes"]
    probe = m["speed_probe"]
    lines = [f"`{doc['command'].strip()}` at {doc['commit']}; {m['cpu_model']}, {m['threads']} threads; GEMM probe "
             f"{probe['start']['fp32_gflops']:.0f} -> {probe['end']['fp32_gflops']:.0f} GFLOP/s fp32. {sh['places']} places, "
             f"{sh['cartesian']} x {sh['cartesian']} Cartesian cells into {sh['rings']} x {sh['sectors']} polar cells; "
             "forward + backward, old and new alternating in every repeat, medians:\n",
             "| case / channels | old ms | new ms | new / old |", "|---|---|---|---|"]  # fmt: skip
    for key, r in doc["results"].items():
        lines.append(f"| {key} | {r['old_ms']:.1f} | {r['new_ms']:.1f} | {r['new_over_old']:.2f} |")
    return "\n".join(lines) + "\n"


RENDER = {"train_step": train_step, "bench_bev": bench_bev, "backbone_budget": backbone_budget,
          "precision_agreement": precision_agreement, "cpu_allocator": cpu_allocator,
          "train_step_round3": lambda: train_step(("round3_before", "round3_after")),
          "bench_bev_round3": lambda: bench_bev("bench_bev_round3_before.json") + "\n" + bench_bev("bench_bev_round3_after.json"),
          "make_train_ab": make_train_ab, "speed_probe": speed_probe,
          "precision_ab": precision_ab, "allocator_test_phase": allocator_test_phase,
          "train_step_round4": train_step_round4, "bench_polar_yaw": bench_polar_yaw,
          "make_train_round4": make_train_round4,
          "make_train_round4_family23": lambda: make_train_round4("make_train_ab_round4_family23.json"),
          "make_train_round4_vanilla_fusion": lambda: make_train_round4("make_train_ab_round4_vanilla_fusion.json"),
          "bench_polar_yaw_family25": lambda: bench_polar_yaw("bench_polar_yaw_family25.json"),
          "bench_bev_round4": lambda: bench_bev("bench_bev_round4_before.json") + "\n" + bench_bev("bench_bev_round4_after.json")}  # fmt: skip


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("doc", nargs="?", type=Path, default=ROOT / "docs" / "performance.md")
    p.add_argument("--check", action="store_true")
    args = p.parse_args(argv)
    text = args.doc.read_text()

    def sub(mt):
        name = mt.group("name")
        if name not in RENDER:
            raise SystemExit(f"{args.doc}: unknown perf table '{name}' (expected one of {sorted(RENDER)})")
        return mt.group(1) + RENDER[name]() + mt.group(4)

    new = BLOCK.sub(sub, text)
    if args.check:
        return int(new != text)
    atomic_write_text(args.doc, new)
    return 0


if __name__ == "__main__":
    sys.exit(main())
