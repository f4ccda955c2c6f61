"""Study definitions (``conf/study/<name>.yaml``) and their expansion into runs.

A study names **arms** (a training recipe: ``bevpr.train`` overrides, or a training-free baseline),
trains each arm with every seed, optionally **evaluates** every trained checkpoint again without
retraining (``bevpr.evaluate`` overrides: held-out sessions, fault draws, towns, rigs), and lists the
**comparisons** its table makes. Layout of a study file::

    title: str                       # the table's title
    paper: str                       # the paper's table / figure it answers (label), or "-"
    question: str                    # what the study asks
    seeds: [0, 1, 2]
    common: [key=value, ...]         # overrides of every training of the study
    pinned: [key=value, ...]         # overrides of every training that are not part of the run folders' names:
                                     # the values a changed default had when the study's runs were trained
                                     # (bevpr.study.recipe checks every new training against its arm's runs)
    arms:                            # name -> {train: [overrides], minutes: est. minutes per run,
      vanilla_rgb: {train: [encoder=vanilla], minutes: 15}     #          kind: train | scan_context}
    evaluations:                     # name -> {overrides: [bevpr.evaluate overrides], sessions: [...], minutes}
    fault_draws:                     # generator of evaluations fault_d<draw> (see :func:`fault_evaluations`)
    table: [EVAL:SESSION, ...]       # the rows of the recall table (default: test:query)
    comparisons:                     # {a: ARM, b: ARM, on: EVAL:SESSION or a list; a_on / b_on per side,
                                     #  metric: R@n (default R@1) | yaw<D (top-1 correct, yaw error < D deg),
                                     #  claim: {paper: "what the paper reports", expect: a | b | none}}
    drops:                           # robustness: {a, b, clean: EVAL:SESSION, on: [EVAL:SESSION, ...], claim}
                                     # compares A's R@1 change clean -> faulty with B's (difference in differences)
    plot: bars | faults | radius | matrix
    radii: [1, 2, ...]               # plot radius: R@5 vs revisit radius (metres)
    extends: OTHER_STUDY             # optional: start from conf/study/OTHER_STUDY.yaml (see :func:`_merge`)

EVAL ``test`` is the training run's own test; other names are entries of ``evaluations`` (a trailing
``*`` pools several, e.g. ``fault_d*``: the fault draws). Run folders are named by the arm and a hash
of everything that makes the run (overrides, seed), under a shared root: two studies that define the
same arm share its trainings.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import yaml


def _conf_dir() -> Path:
    """The checkout's ``conf/`` when bevpr runs from one, else the copy installed as the package ``bevpr.conf``."""
    package = Path(__file__).resolve().parents[1]  # src/bevpr
    checkout = package.parents[1] / "conf"
    return checkout if (checkout / "train.yaml").is_file() else package / "conf"


CONF_DIR = _conf_dir()
STUDY_DIR = CONF_DIR / "study"
ARM_KINDS = ("train", "scan_context")
PLOTS = ("bars", "faults", "radius", "matrix")


class StudyError(ValueError):
    """A study file that is missing or malformed (the message names the file and the key)."""


@dataclass(frozen=True)
class Arm:
    name: str
    kind: str
    overrides: tuple[str, ...]
    minutes: float
    cost: str = "estimate"  # where ``minutes`` comes from: "measured (...)" or "estimate"


@dataclass(frozen=True)
class Evaluation:
    name: str
    overrides: tuple[str, ...]
    sessions: tuple[str, ...]
    minutes: float
    levels: dict = field(default_factory=dict, hash=False, compare=False)  # session -> (family, level)


@dataclass(frozen=True)
class Side:
    arm: str
    on: str  # EVAL pattern
    session: str

    @property
    def text(self) -> str:
        return f"{self.arm} ({self.on}:{self.session})"


@dataclass(frozen=True)
class Claim:
    """What the paper says of a comparison: its numbers (text) and which side it finds better (a, b or none)."""

    paper: str
    expect: str  # a | b | none
    entry: str = ""  # the study file's entry it comes from (comparisons[i] / drops[i]): one claim, several levels


@dataclass(frozen=True)
class Metric:
    """What a comparison counts per query: ``R@n`` (a correct place among the top n retrieved), or ``yaw<D``
    (top-1 correct and its relative yaw error under D degrees: the paper's yaw table asks how often the heading
    is right as well as the place)."""

    label: str = "R@1"
    n: int = 1
    yaw_max_deg: float | None = None

    @property
    def words(self) -> str:
        """The metric as a report's sentence names it."""
        return self.label if self.yaw_max_deg is None else f"top-1 correct with yaw error < {self.yaw_max_deg:g} deg"


R_AT_1 = Metric()  # the default metric of a comparison

_METRIC = re.compile(r"R@(?P<n>[1-9][0-9]*)|yaw<(?P<deg>[0-9]+(?:\.[0-9]+)?)")


def parse_metric(text, where: str) -> Metric:
    """``R@n`` or ``yaw<D`` (D in degrees, > 0) -> :class:`Metric`; a :class:`StudyError` naming ``where``."""
    m = _METRIC.fullmatch(str(text).replace(" ", ""))
    if m is None or (m["deg"] is not None and float(m["deg"]) <= 0):
        raise StudyError(f"{where}: expected R@n (n >= 1) or yaw<D (D > 0 degrees), got {text!r}")
    if m["n"] is not None:
        return Metric(f"R@{int(m['n'])}", int(m["n"]))
    deg = float(m["deg"])
    return Metric(f"yaw<{deg:g}", 1, deg)


@dataclass(frozen=True)
class Comparison:
    a: Side
    b: Side
    claim: Claim | None = None
    metric: Metric = R_AT_1


@dataclass(frozen=True)
class Drop:
    """A's R@1 change from ``a_clean`` to ``a`` (a faulty evaluation) against B's: (A - A_clean) - (B - B_clean)."""

    a: Side
    b: Side
    a_clean: Side
    b_clean: Side
    claim: Claim | None = None


@dataclass
class Study:
    name: str
    path: Path
    title: str
    paper: str
    question: str
    seeds: tuple[int, ...]
    common: tuple[str, ...]
    arms: dict[str, Arm]
    evaluations: dict[str, Evaluation]
    table: list[tuple[str, str]]
    comparisons: list[Comparison]
    plot: str
    radii: tuple[float, ...]
    raw: dict
    drops: list[Drop] = field(default_factory=list)
    pinned: tuple[str, ...] = ()

    def eval_names(self, pattern: str) -> list[str]:
        """The evaluation names an EVAL pattern selects (``test`` is the training's own test)."""
        if pattern == "test":
            return ["test"]
        out = [n for n in self.evaluations if fnmatch.fnmatchcase(n, pattern)]
        if not out:
            raise StudyError(
                f"{self.path}: '{pattern}' names no evaluation (known: test, {', '.join(self.evaluations)})"
            )
        return out


def _where(path: Path, key: str) -> str:
    return f"{path}: {key}"


def _overrides(value, where: str) -> tuple[str, ...]:
    if value is None:
        return ()
    if not isinstance(value, list) or not all(isinstance(v, str) and "=" in v for v in value):
        raise StudyError(f"{where}: expected a list of 'key=value' overrides, got {value!r}")
    return tuple(value)


def _side(study_path: Path, entry: dict, which: str, arms: dict) -> list[Side]:
    arm = entry.get(which)
    if arm not in arms:
        raise StudyError(f"{_where(study_path, f'comparisons.{which}')}: unknown arm {arm!r} (known: {sorted(arms)})")
    on = entry.get(f"{which}_on", entry.get("on", "test:query"))
    out = []
    for item in [on] if isinstance(on, str) else list(on):
        ev, sep, sess = str(item).partition(":")
        if not sep or not sess:
            raise StudyError(f"{_where(study_path, 'comparisons.on')}: expected EVAL:SESSION, got {item!r}")
        out.append(Side(arm, ev, sess))
    return out


COMPARISON_KEYS = ("a", "b", "on", "a_on", "b_on", "metric", "claim")
DROP_KEYS = ("a", "b", "clean", "on", "claim")


def _entry(c, where: str, known: tuple[str, ...]) -> dict:
    """A comparison / drop entry with its keys checked. YAML 1.1 (PyYAML) reads a bare ``on:`` key as the
    boolean True: it is taken as ``on`` here, never dropped (a dropped ``on`` would silently compare the
    training's own test instead of the sessions named)."""
    if not isinstance(c, dict):
        raise StudyError(f"{where}: expected a mapping with keys {list(known)}, got {c!r}")
    out = {("on" if k is True else k): v for k, v in c.items()}
    unknown = [k for k in out if k not in known]
    if unknown:
        raise StudyError(f"{where}: unknown key(s) {unknown} (known: {list(known)})")
    return out


def _claim(entry: dict, where: str, name: str) -> Claim | None:
    c = entry.get("claim")
    if c is None:
        return None
    if not isinstance(c, dict) or c.get("expect") not in ("a", "b", "none") or not c.get("paper"):
        raise StudyError(f"{where}.claim: expected {{paper: str, expect: a | b | none}}, got {c!r}")
    return Claim(str(c["paper"]), str(c["expect"]), name)


def fault_evaluations(spec: dict, where: str) -> dict[str, Evaluation]:
    """``fault_draws: {draws: [0, 1, 2], minutes: m, sessions: {NAME: {family, level, faults: {...}}}}``
    -> evaluations ``fault_d<draw>``, each evaluating every NAME with ``faults.seed = draw``.

    Each NAME is defined completely by the study (``base: query``, every fault key set, the ones not
    given at 0), so the levels and draws do not depend on how the world config defines its sessions.
    One draw is one rig (the faults are drawn per camera from ``faults.seed`` and the world seed)."""
    from bevpr.data.synthetic.faults import FAULT_DEFAULTS

    draws = spec.get("draws")
    sessions = spec.get("sessions")
    if not isinstance(draws, list) or not draws or not isinstance(sessions, dict) or not sessions:
        raise StudyError(f"{where}: needs draws: [int, ...] and sessions: {{name: {{family, level, faults}}}}")
    out = {}
    for d in draws:
        ov, levels = [f"data.test.queries=[{','.join(sessions)}]"], {}
        for name, s in sessions.items():
            faults = dict(s.get("faults") or {})
            unknown = set(faults) - set(FAULT_DEFAULTS)
            if unknown or "family" not in s or "level" not in s:
                raise StudyError(
                    f"{where}.sessions.{name}: needs family, level and faults with keys of {sorted(FAULT_DEFAULTS)}"
                    + (f" (unknown {sorted(unknown)})" if unknown else "")
                )
            ov.append(f"+data.world.sessions.{name}.base={s.get('base', 'query')}")
            for k in FAULT_DEFAULTS:
                v = int(d) if k == "seed" else float(faults.get(k, 0.0))
                ov.append(f"+data.world.sessions.{name}.faults.{k}={v}")
            levels[name] = (str(s["family"]), float(s["level"]))
        out[f"fault_d{d}"] = Evaluation(
            f"fault_d{d}", tuple(ov), tuple(sessions), float(spec.get("minutes", 2.0)), levels
        )
    return out


def _merge(parent: dict, child: dict) -> dict:
    """The study ``child`` on top of ``parent``: mappings merge key by key, recursively (so a child can change
    ``fault_draws.minutes`` and keep the parent's fault sessions); lists and scalars replace. ``arms`` is the
    exception: a child that names arms replaces the parent's set whole, since inheriting the parent's arms
    beside the child's would silently train them too."""
    out = dict(parent)
    for k, v in child.items():
        if k != "arms" and isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = v
    return out


def _read_raw(path: Path, study_dir: Path, chain: tuple[str, ...]) -> dict:
    """The YAML of a study file with its ``extends`` chain resolved (parents looked up in ``study_dir``)."""
    try:
        raw = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise StudyError(f"{path}: not valid YAML ({e})") from e
    if not isinstance(raw, dict):
        raise StudyError(f"{path}: expected a mapping of study keys, got {type(raw).__name__}")
    parent = raw.pop("extends", None)
    if parent is None:
        return raw
    where = _where(path, "extends")
    if not isinstance(parent, str) or not parent:
        raise StudyError(f"{where}: expected the name of another study, got {parent!r}")
    if parent in (*chain, path.stem):
        raise StudyError(f"{where}: {parent!r} extends itself through {' -> '.join((*chain, path.stem, parent))}")
    ppath = study_dir / f"{parent}.yaml"
    if not ppath.is_file():
        known = sorted(q.stem for q in study_dir.glob("*.yaml"))
        raise StudyError(f"{where}: no study {parent!r} in {study_dir} (known: {', '.join(known)})")
    return _merge(_read_raw(ppath, study_dir, (*chain, path.stem)), raw)


def load_study(name_or_path: str | Path, study_dir: Path = STUDY_DIR) -> Study:
    """Read and check a study file (``NAME`` -> ``conf/study/NAME.yaml``, or a path)."""
    p = Path(name_or_path)
    path = p if p.suffix in (".yaml", ".yml") else Path(study_dir) / f"{name_or_path}.yaml"
    if not path.is_file():
        known = sorted(q.stem for q in Path(study_dir).glob("*.yaml"))
        raise StudyError(f"{path}: no such study (known: {', '.join(known)})")
    raw = _read_raw(path, Path(study_dir), ())
    if not isinstance(raw.get("arms"), dict) or not raw["arms"]:
        raise StudyError(f"{_where(path, 'arms')}: a study needs at least one arm")
    arms = {}
    for n, a in raw["arms"].items():
        a = a or {}
        kind = a.get("kind", "train")
        if kind not in ARM_KINDS:
            raise StudyError(f"{_where(path, f'arms.{n}.kind')}: expected one of {ARM_KINDS}, got {kind!r}")
        ov = _overrides(a.get("train"), _where(path, f"arms.{n}.train"))
        arms[n] = Arm(n, kind, ov, float(a.get("minutes", 10)), str(a.get("cost", "estimate")))
    evals = {}
    for n, e in (raw.get("evaluations") or {}).items():
        ov = _overrides(e.get("overrides"), _where(path, f"evaluations.{n}.overrides"))
        evals[n] = Evaluation(n, ov, tuple(e.get("sessions") or ["query"]), float(e.get("minutes", 2.0)))
    if raw.get("fault_draws"):
        evals.update(fault_evaluations(raw["fault_draws"], _where(path, "fault_draws")))
    seeds = raw.get("seeds", [0, 1, 2])
    if not isinstance(seeds, list) or not all(isinstance(s, int) for s in seeds) or not seeds:
        raise StudyError(f"{_where(path, 'seeds')}: expected a list of integers, got {seeds!r}")
    plot = raw.get("plot", "bars")
    if plot not in PLOTS:
        raise StudyError(f"{_where(path, 'plot')}: expected one of {PLOTS}, got {plot!r}")
    table = []
    for item in raw.get("table") or ["test:query"]:
        ev, _, sess = str(item).partition(":")
        table.append((ev, sess or "query"))
    comps = []
    for i, c in enumerate(raw.get("comparisons") or []):
        c = _entry(c, _where(path, f"comparisons[{i}]"), COMPARISON_KEYS)
        sa, sb = _side(path, c, "a", arms), _side(path, c, "b", arms)
        if len(sa) != len(sb):
            raise StudyError(f"{_where(path, f'comparisons[{i}]')}: a_on and b_on list different numbers of items")
        claim = _claim(c, _where(path, f"comparisons[{i}]"), f"comparisons[{i}]")
        metric = parse_metric(c.get("metric", "R@1"), _where(path, f"comparisons[{i}].metric"))
        comps += [Comparison(x, y, claim, metric) for x, y in zip(sa, sb)]
    drops = []
    for i, c in enumerate(raw.get("drops") or []):
        where = _where(path, f"drops[{i}]")
        c = _entry(c, where, DROP_KEYS)
        if "clean" not in c or "on" not in c:
            raise StudyError(f"{where}: expected {{a, b, clean: EVAL:SESSION, on: [EVAL:SESSION, ...]}}, got {c!r}")
        sa, sb = _side(path, c, "a", arms), _side(path, c, "b", arms)
        ca = _side(path, {"a": c["a"], "on": c["clean"]}, "a", arms)[0]
        cb = _side(path, {"b": c["b"], "on": c["clean"]}, "b", arms)[0]
        claim = _claim(c, where, f"drops[{i}]")
        drops += [Drop(x, y, ca, cb, claim) for x, y in zip(sa, sb)]
    study = Study(
        name=path.stem,
        path=path,
        title=str(raw.get("title", path.stem)),
        paper=str(raw.get("paper", "-")),
        question=str(raw.get("question", "")).strip(),
        seeds=tuple(seeds),
        common=_overrides(raw.get("common"), _where(path, "common")),
        arms=arms,
        evaluations=evals,
        table=table,
        comparisons=comps,
        plot=plot,
        radii=tuple(float(r) for r in raw.get("radii", [1, 2, 3, 5, 7.5, 10, 15, 20, 25])),
        raw=raw,
        drops=drops,
        pinned=_overrides(raw.get("pinned"), _where(path, "pinned")),
    )
    for ev, _ in table:
        study.eval_names(ev)
    for c in [*comps, *drops]:
        study.eval_names(c.a.on), study.eval_names(c.b.on)
    for d in drops:
        study.eval_names(d.a_clean.on), study.eval_names(d.b_clean.on)
    return study


def list_studies(study_dir: Path = STUDY_DIR) -> list[str]:
    """The study names, in their ``order`` (the issue's priority), then by name."""

    def order(p: Path) -> tuple[float, str]:
        try:
            raw = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError:
            raw = {}
        return float(raw.get("order", 1e9)) if isinstance(raw, dict) else 1e9, p.stem

    return [p.stem for p in sorted(Path(study_dir).glob("*.yaml"), key=order)]


@dataclass
class RunItem:
    """One process of a study: a training (or baseline), or an evaluation of a trained checkpoint."""

    kind: str  # train | evaluate | scan_context
    arm: str
    seed: int | None
    evaluation: str  # "test" for trainings
    run_dir: Path
    overrides: tuple[str, ...]
    minutes: float
    parent: RunItem | None = None  # the training an evaluation evaluates
    cost: str = "estimate"  # where ``minutes`` comes from (the arm's ``cost``)

    @property
    def label(self) -> str:
        s = "" if self.seed is None else f" seed {self.seed}"
        return f"{self.arm}{s}" + ("" if self.evaluation == "test" else f" @ {self.evaluation}")


def _digest(parts) -> str:
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:8]


def expand_runs(study: Study, root: Path, extra: tuple[str, ...] = ()) -> list[RunItem]:
    """Every run of the study in order (trainings first, each followed by its evaluations).

    ``extra`` overrides (command line) apply to every training and enter the run folders' names."""
    items: list[RunItem] = []
    for arm in study.arms.values():
        if arm.kind == "scan_context":
            ov = (*study.common, *arm.overrides, *extra)
            items.append(
                RunItem(
                    "scan_context",
                    arm.name,
                    None,
                    "test",
                    root / f"{arm.name}-{_digest([arm.kind, ov])}",
                    ov,
                    arm.minutes,
                    cost=arm.cost,
                )
            )
            continue
        train_ov = (*study.common, *arm.overrides, *extra)
        folder = root / f"{arm.name}-{_digest(['train', train_ov])}"
        for seed in study.seeds:
            # pins right after common: an arm's or the command line's own value of a pinned key still wins
            ov = (*study.common, *study.pinned, *arm.overrides, *extra, f"seed={seed}")
            t = RunItem("train", arm.name, seed, "test", folder / f"seed{seed}", ov, arm.minutes, cost=arm.cost)
            items.append(t)
            for ev in study.evaluations.values():
                d = t.run_dir / "eval" / f"{ev.name}-{_digest(list(ev.overrides))}"
                items.append(RunItem("evaluate", arm.name, seed, ev.name, d, ev.overrides, ev.minutes, parent=t))
    return items


def select_runs(studies: list[Study], items_of: dict[str, list[RunItem]], only: list[str]) -> dict[str, list[RunItem]]:
    """The runs of ``--only ARM[:SEED]`` (repeatable): those trainings and their evaluations, per study; every run
    when ``only`` is empty. A :class:`StudyError` names an arm no study defines or a seed the arm's study lacks."""
    if not only:
        return items_of
    wanted: list[tuple[str, int | None]] = []
    for o in only:
        arm, sep, seed = o.partition(":")
        owners = [st for st in studies if arm in st.arms]
        if not owners:
            known = sorted({a for st in studies for a in st.arms})
            raise StudyError(f"--only {o}: no study here has an arm {arm!r} (known: {', '.join(known)})")
        if sep and not (seed.isdigit() and any(int(seed) in st.seeds for st in owners)):
            seeds = sorted({s for st in owners for s in st.seeds})
            raise StudyError(f"--only {o}: expected ARM or ARM:SEED with a seed of {seeds}, got seed {seed!r}")
        wanted.append((arm, int(seed) if sep else None))
    return {
        name: [it for it in items if any(it.arm == a and s in (None, it.seed) for a, s in wanted)]
        for name, items in items_of.items()
    }
