"""Run a study's runs: skip the finished ones, resume the interrupted ones, report progress and time left.

Each run is one process (``bevpr.train``, ``bevpr.evaluate`` or the Scan Context baseline) with its
folder fixed by the study (``hydra.run.dir``), so an interruption at any point loses at most the
epoch in progress:

- **done**: the folder holds ``test_queries.csv`` and ``test_summary.json`` (written last, atomically);
  skipped. ``study_run.json`` beside them records the command, wall time, exit status and commit.
- **resume**: a training folder with ``checkpoints/last.ckpt`` (saved after every epoch) but no test
  files restarts from it (``ckpt_path=<that file>``, never a search elsewhere).
- **blocked**: an evaluation whose training is done but whose ``checkpoints/best.ckpt`` is not there: the
  training's run files came from elsewhere (the committed archive holds no checkpoints, and a study run on
  another machine leaves its checkpoints there). Skipped with a message; moving that training's folder
  aside retrains it (the dry run and the budget count that training again). A training shared by several
  studies then gives all of them the new run's numbers once its files are archived.
- **pending**: everything else (an evaluation waits for its training's ``best.ckpt``).

With ``launcher`` (e.g. ``submitit_slurm``) each run is a one-job Hydra multirun through that launcher
(``-m hydra/launcher=<launcher> hydra.sweep.dir=<folder> hydra.sweep.subdir=<leaf>``), and up to
``jobs`` of them are in flight at once.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from bevpr.reporting.run_files import atomic_write_text
from bevpr.study.spec import RunItem

DONE_FILES = ("test_queries.csv", "test_summary.json")
RECORD = "study_run.json"


def _finished(run_dir: Path) -> bool:
    return all((run_dir / f).is_file() for f in DONE_FILES)


def run_status(item: RunItem) -> str:
    """``done`` | ``resume`` | ``blocked`` | ``pending`` (see the module doc)."""
    if _finished(item.run_dir):
        return "done"
    if item.kind == "train" and (item.run_dir / "checkpoints" / "last.ckpt").is_file():
        return "resume"
    if missing_checkpoint(item) is not None:
        return "blocked"
    return "pending"


def missing_checkpoint(item: RunItem) -> Path | None:
    """The ``best.ckpt`` an evaluation needs when its training is done but that file is not there, else None."""
    if item.kind != "evaluate" or item.parent is None:
        return None
    if not _finished(item.parent.run_dir):
        return None  # the training has yet to run (or finish): the evaluation waits
    ckpt = item.parent.run_dir / "checkpoints" / "best.ckpt"
    return None if ckpt.is_file() else ckpt


def retrainings(items: Sequence[RunItem]) -> list[RunItem]:
    """The finished trainings whose checkpoint is missing while an evaluation of ``items`` still needs it
    (each once, in order): the work left includes training them again."""
    out: list[RunItem] = []
    for it in items:
        if run_status(it) == "blocked" and it.parent not in out:
            out.append(it.parent)
    return out


def command(item: RunItem, launcher: str | None = None, python: str = sys.executable) -> list[str]:
    """The process of a run (argv). Trainings resume from their own ``last.ckpt`` when it exists."""
    d = item.run_dir.resolve()
    if launcher:
        place = ["-m", f"hydra/launcher={launcher}", f"hydra.sweep.dir={d.parent}", f"hydra.sweep.subdir={d.name}"]
    else:
        place = [f"hydra.run.dir={d}"]
    if item.kind == "train":
        resume = [f"ckpt_path={d / 'checkpoints' / 'last.ckpt'}"] if run_status(item) == "resume" else []
        return [python, "-m", "bevpr.train", *item.overrides, *resume, *place]
    if item.kind == "evaluate":
        ckpt = item.parent.run_dir.resolve() / "checkpoints" / "best.ckpt"
        return [python, "-m", "bevpr.evaluate", f"ckpt_path={ckpt}", *item.overrides, *place]
    if item.kind == "scan_context":
        return [python, "-m", "bevpr.baselines.scan_context", f"--out={d}", *item.overrides]
    raise ValueError(f"unknown run kind {item.kind!r}")


def read_record(item: RunItem) -> dict | None:
    p = item.run_dir / RECORD
    try:
        return json.loads(p.read_text()) if p.is_file() else None
    except json.JSONDecodeError:
        return None


def measured_minutes(items: Sequence[RunItem]) -> dict[tuple[str, str], float]:
    """Mean measured wall minutes of the finished runs (not resumed ones), per (kind, arm) and per (kind, "*")."""
    acc: dict[tuple[str, str], list[float]] = {}
    for it in items:
        rec = read_record(it)
        # a resumed run's wall time is its last part only: not a run's cost
        if rec and rec.get("returncode") == 0 and rec.get("wall_s") and not rec.get("resumed"):
            for key in ((it.kind, it.arm if it.kind == "train" else it.evaluation), (it.kind, "*")):
                acc.setdefault(key, []).append(float(rec["wall_s"]) / 60.0)
    return {k: sum(v) / len(v) for k, v in acc.items()}


def estimate_minutes(item: RunItem, measured: dict) -> tuple[float, bool]:
    """(minutes, measured?) of a run: the measured mean of its arm (trainings) or evaluation, else the study's estimate."""
    key = (item.kind, item.arm if item.kind == "train" else item.evaluation)
    if key in measured:
        return measured[key], True
    return item.minutes, False


def _fmt_min(m: float) -> str:
    return f"{m:.0f} min" if m < 120 else f"{m / 60:.1f} h"


_LIVE: set[subprocess.Popen] = set()  # the run processes in flight (stopped with the study: see run_all)


def default_execute(argv: list[str], log_path: Path) -> int:
    """Run a process with its output in ``log_path`` (appended; a resumed run keeps its earlier log)."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    with open(log_path, "a") as log:
        log.write(f"\n$ {' '.join(argv)}\n")
        log.flush()
        proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT)
        _LIVE.add(proc)
        try:
            return proc.wait()
        finally:
            _LIVE.discard(proc)


def stop_runs(grace_s: float = 30.0) -> None:
    """Terminate the run processes still in flight (then kill after ``grace_s``): an interrupted study leaves
    no orphan training that a restarted study would run a second time into the same folder."""
    procs = list(_LIVE)
    for p in procs:
        p.terminate()
    for p in procs:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()


def run_all(
    items: Sequence[RunItem],
    launcher: str | None = None,
    jobs: int = 1,
    execute: Callable[[list[str], Path], int] = default_execute,
    print_fn: Callable[[str], None] = print,
    keep_going: bool = True,
    drift: Callable[[Path, tuple[str, ...]], list[str]] | None = None,
) -> dict[str, int]:
    """Run every run that is not done, in order (an evaluation after its training), ``jobs`` at a time.

    Prints one progress line per finished run with the estimated time left (from the measured wall
    times of the runs done so far, else the study's per-run estimates). Returns counts
    ``{"done_before", "ran", "failed", "blocked"}``. ``execute(argv, log_path) -> returncode``.
    An interruption (Ctrl-C, SIGTERM, a crash) terminates the runs in flight (:func:`stop_runs`); their
    folders stay resumable.

    A training whose config would differ from its arm's runs already there (``drift``, by default
    :func:`bevpr.study.recipe.recipe_drift`) is not started: it is counted blocked with the differing keys
    printed, and its evaluations are skipped.
    """
    from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait

    from bevpr.reporting.results import git_commit
    from bevpr.study.recipe import recipe_drift

    drift = drift or recipe_drift

    todo = [it for it in items if run_status(it) != "done"]
    counts = {"done_before": len(items) - len(todo), "ran": 0, "failed": 0, "blocked": 0}
    if not todo:
        print_fn(f"all {len(items)} runs done")
        return counts
    commit = git_commit()  # of the code the runs are started from (+dirty: uncommitted changes)
    failed: set[Path] = set()
    started = time.time()
    pending = list(todo)
    running: dict = {}

    def launch(it: RunItem, pool) -> None:
        argv = command(it, launcher)
        status = run_status(it)
        print_fn(f"start {it.label} ({status}) -> {it.run_dir}")
        running[pool.submit(execute, argv, it.run_dir / "study_log.txt")] = (it, argv, time.time(), status)

    def finish(fut) -> None:
        it, argv, t0, status = running.pop(fut)
        try:
            rc = int(fut.result())
        except Exception as e:  # noqa: BLE001 - a crashed executor is a failed run, not a dead study
            print_fn(f"{it.label}: {e}")
            rc = -1
        wall = time.time() - t0
        ok = rc == 0 and run_status(it) == "done"
        rec = {"command": argv, "returncode": rc, "wall_s": wall, "started": t0, "resumed": status == "resume"}
        rec["commit"] = commit
        if it.run_dir.is_dir() or ok:
            atomic_write_text(it.run_dir / RECORD, json.dumps(rec, indent=1))
        counts["ran" if ok else "failed"] += 1
        if not ok:
            failed.add(it.run_dir)
            if not keep_going:
                pending.clear()
        left = [x for x in pending if x.parent is None or x.parent.run_dir not in failed]
        left += [x for x, *_ in running.values()]
        measured = measured_minutes(items)
        eta = sum(estimate_minutes(x, measured)[0] for x in left) / max(1, jobs)
        n_done = counts["done_before"] + counts["ran"]
        what = "done" if ok else f"FAILED (rc {rc}, log {it.run_dir / 'study_log.txt'})"
        print_fn(
            f"[{n_done}/{len(items)}] {what} "
            f"{it.label} in {_fmt_min(wall / 60)}; {len(left)} left, about {_fmt_min(eta)} "
            f"(elapsed {_fmt_min((time.time() - started) / 60)})"
        )

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        try:
            while pending or running:
                for it in list(pending):
                    if len(running) >= max(1, jobs):
                        break
                    if it.parent is not None and it.parent.run_dir in failed:
                        pending.remove(it)
                        counts["blocked"] += 1
                        print_fn(f"skip {it.label}: its training failed")
                        continue
                    ckpt = missing_checkpoint(it)
                    if ckpt is not None:
                        pending.remove(it)
                        counts["blocked"] += 1
                        print_fn(
                            f"skip {it.label}: its training is done but {ckpt} is not there (run files from "
                            f"another machine or the archive?); move {it.parent.run_dir} aside to retrain it"
                        )
                        continue
                    if it.parent is not None and run_status(it.parent) != "done":
                        continue  # waits for its training
                    pending.remove(it)
                    why = drift(it.run_dir, it.overrides) if it.kind == "train" else []
                    if why:
                        counts["blocked"] += 1
                        failed.add(it.run_dir)
                        print_fn(
                            f"skip {it.label}: its config would differ from the runs of its arm already there "
                            "(a default changed, or precision=auto resolves differently on this machine):\n  "
                            + "\n  ".join(why)
                            + "\n  to train it like them, state their values under `pinned:` in the study file; "
                            f"to retrain the arm with today's config, move {it.run_dir.parent} aside"
                        )
                        continue
                    launch(it, pool)
                if not running:
                    break
                finished, _ = wait(list(running), return_when=FIRST_COMPLETED)
                for fut in finished:
                    finish(fut)
        except BaseException:  # stop the children before the pool waits for their threads
            stop_runs()
            raise
    return counts


def budget_lines(items: Sequence[RunItem], jobs: int = 1) -> tuple[list[str], float]:
    """Dry run: one line per run (status, minutes, measured or estimate) and the minutes left, which include
    training again the finished trainings whose checkpoint a blocked evaluation needs."""
    measured = measured_minutes(items)
    again = retrainings(items)
    lines, left = [], 0.0
    for it in items:
        st = run_status(it)
        m, real = estimate_minutes(it, measured)
        if st != "done" or it in again:
            left += m
        src = "measured here" if real else it.cost
        note = "  (checkpoint missing: counted as trained again)" if it in again else ""
        lines.append(f"{st:8s} {m:6.1f} min ({src})  {it.label}  -> {it.run_dir}{note}")
    return lines, left / max(1, jobs)
