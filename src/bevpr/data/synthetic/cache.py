"""Cache keys and on-disk layout of the synthetic world.

One world (town + rig + image size + seed + generator code) is a directory; each session in it is
rendered per region, lazily, under a key of its own::

    <data.root>/<world key>/
        sessions/<name>-<session key>/<region>/   one rendered (session, region) unit: a complete
                                                  session directory (images/, scans/, frames.csv, ...)
        views/<view key>/                         a dataset root (dataset.json) for one request: per
                                                  session a frames table over the requested regions
                                                  and links to the units

* world key: hash of ``data.world`` without its sessions (size preset applied), ``data.rig``,
  ``data.image_size``, ``data.seed``, :data:`GENERATOR_VERSION` and a fingerprint of the generator's
  code (:func:`generator_fingerprint`: its modules and the shared functions it renders and writes
  with), so a change to the code that renders the data is a new key, while formatting, comments and
  docstrings are not;
* session key: hash of the world key, the session's name and its full spec (defaults and ``base``
  applied): adding a session or changing one leaves every other session's key, and its renders, alone.
"""

from __future__ import annotations

import ast
import hashlib
import importlib
import inspect
import json
import textwrap
from collections.abc import Mapping, Sequence
from functools import lru_cache
from pathlib import Path

from bevpr.data.synthetic.sessions import session_specs
from bevpr.data.synthetic.world import REGION_ORDER, resolve_world_params

GENERATOR_VERSION = 2
DEFAULT_LIDAR = {
    "beams": 32,
    "vfov_deg": [-25.0, 15.0],
    "azimuth_resolution_deg": 1.0,
    "max_range": 60.0,
    "min_range": 1.0,
    "range_noise": 0.02,
    "height": 1.9,
}
# The generator's own modules (relative to the bevpr package), all of whose code decides the rendered
# data, and the functions of shared modules it renders and writes with (module:qualified name): a
# refactor elsewhere in those shared modules does not invalidate the cache, a change to these does.
_PKG = Path(__file__).resolve().parents[2]
FINGERPRINT_FILES = tuple(
    sorted(
        str(p.relative_to(_PKG))
        for p in (_PKG / "data" / "synthetic").glob("*.py")
        if p.name not in ("__init__.py", "preview.py", "cache.py", "store.py", "workers.py")
    )
)
FINGERPRINT_FUNCTIONS = (
    "bevpr.geometry.transforms:make_se3",
    "bevpr.geometry.transforms:rot_x",
    "bevpr.geometry.transforms:rot_y",
    "bevpr.geometry.transforms:rot_z",
    "bevpr.geometry.transforms:matrix_to_quat",
    "bevpr.geometry.transforms:transform_points",
    "bevpr.data.format:encode_image",
    "bevpr.data.format:write_scan",
    "bevpr.data.format:frames_to_csv",
    "bevpr.data.format:SessionWriter",
    "bevpr.data.format:RigCalibration",
    "bevpr.data.format:CameraCalibration",
)


def plain(x):
    """OmegaConf / mapping -> plain python containers."""
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(x, DictConfig | ListConfig):
            return OmegaConf.to_container(x, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    if isinstance(x, Mapping):
        return {k: plain(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [plain(v) for v in x]
    return x


def _code_of(path_or_source: Path | str) -> str:
    """The AST without docstrings of a module file (or of source text): what the code does, not how
    it is formatted or commented."""
    text = path_or_source.read_text() if isinstance(path_or_source, Path) else path_or_source
    tree = ast.parse(textwrap.dedent(text))
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if isinstance(body, list) and body and isinstance(body[0], ast.Expr):
            if isinstance(body[0].value, ast.Constant) and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree, annotate_fields=False)


@lru_cache(maxsize=1)
def generator_fingerprint() -> str:
    """Hash (12 hex digits) of the code of :data:`FINGERPRINT_FILES` and :data:`FINGERPRINT_FUNCTIONS`."""
    h = hashlib.sha1()
    for rel in FINGERPRINT_FILES:
        h.update(rel.encode())
        h.update(_code_of(_PKG / rel).encode())
    for name in FINGERPRINT_FUNCTIONS:
        module, qual = name.split(":")
        obj = importlib.import_module(module)
        for part in qual.split("."):
            obj = getattr(obj, part)
        h.update(name.encode())
        h.update(_code_of(inspect.getsource(obj)).encode())
    return h.hexdigest()[:12]


def synthetic_config(data_cfg: Mapping) -> dict:
    """The settings that define the generated world and its sessions, from a data config:
    ``{world (with 'sessions': name -> full spec), rig, image_size, seed, version, code}``."""
    d = plain(data_cfg)
    for key in ("root", "seed", "rig", "image_size"):
        if key not in d:
            raise ValueError(f"config key 'data.{key}' is missing for data=synthetic")
    world = dict(d.get("world") or {})
    world["lidar"] = {**DEFAULT_LIDAR, **{k: v for k, v in (world.get("lidar") or {}).items() if v is not None}}
    world = resolve_world_params(world)
    world["sessions"] = session_specs(world)
    world.pop("extra_queries", None)
    return {
        "world": world,
        "rig": d["rig"],
        "image_size": [int(v) for v in d["image_size"]],
        "seed": int(d["seed"]),
        "version": GENERATOR_VERSION,
        "code": generator_fingerprint(),
    }


def _hash(obj) -> str:
    return hashlib.sha1(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:10]


def world_config(cfg: dict) -> dict:
    """The world part of a :func:`synthetic_config` (everything but the sessions)."""
    return {**cfg, "world": {k: v for k, v in cfg["world"].items() if k != "sessions"}}


def dataset_key(cfg: dict) -> str:
    """World key (10 hex digits) of a :func:`synthetic_config` dict."""
    return _hash(world_config(cfg))


def session_key(cfg: dict, name: str) -> str:
    """Key (10 hex digits) of one session of a world: its name, its full spec and the world key."""
    spec = cfg["world"]["sessions"].get(name)
    if spec is None:
        raise KeyError(name)
    return _hash({"world": dataset_key(cfg), "name": name, "spec": spec})


def _uses(data_cfg: Mapping) -> list[tuple[str, str, str]]:
    """(session, region, config key) for every use of a session in the data config."""
    d = plain(data_cfg)
    uses = []
    pairs = [("train", "data.train_sessions", d.get("train_sessions"))]
    for region in ("val", "test"):
        split = d.get(region) or {}
        pairs += [(region, f"data.{region}.{k}", split.get(k)) for k in ("database", "queries")]
    for region, key, names in pairs:
        for n in [] if names is None else [names] if isinstance(names, str) else list(names):
            uses.append((str(n), region, key))
    return uses


def session_roles(data_cfg: Mapping) -> dict[str, list[str]]:
    """Session name -> the regions the data config uses it in, in first-use order:
    ``data.train_sessions`` -> train, ``data.val.{database,queries}`` -> val, ``data.test.*`` -> test."""
    roles: dict[str, list[str]] = {}
    for n, region, _ in _uses(data_cfg):
        roles.setdefault(n, [])
        if region not in roles[n]:
            roles[n].append(region)
    return roles


def requested_units(
    data_cfg: Mapping, cfg: dict, sessions: Sequence[str] | None, regions: Sequence[str] | None
) -> dict[str, list[str]]:
    """Session -> regions to provide. ``sessions`` None: every session the data config uses;
    ``regions`` None: per session, the regions it is used in (a session the config does not use:
    ``test``). Unknown names are a ``ValueError`` naming the config keys and the known sessions."""
    roles = session_roles(data_cfg)
    where = {n: key for n, _, key in reversed(_uses(data_cfg))}
    known = list(cfg["world"]["sessions"])
    names = list(roles) if sessions is None else [str(s) for s in sessions]
    for n in names:
        if n not in cfg["world"]["sessions"]:
            raise ValueError(
                f"unknown synthetic session '{n}' (in {where.get(n, 'the requested sessions')}); sessions are defined "
                f"under data.world.sessions and picked by data.test.queries / data.val.queries / "
                f"data.train_sessions; known sessions: {known}"
            )
    if regions is not None:
        bad = [r for r in regions if r not in REGION_ORDER]
        if bad:
            raise ValueError(f"unknown region(s) {bad}; regions are {list(REGION_ORDER)}")
    out = {}
    for n in dict.fromkeys(names):
        want = list(regions) if regions is not None else (roles.get(n) or ["test"])
        out[n] = [r for r in REGION_ORDER if r in want]
    return out


def world_dir(data_cfg: Mapping, cfg: dict) -> Path:
    return Path(str(plain(data_cfg)["root"])) / dataset_key(cfg)


def unit_dir(world: Path, cfg: dict, name: str, region: str) -> Path:
    return world / "sessions" / f"{name}-{session_key(cfg, name)}" / region


def view_key(cfg: dict, units: Mapping[str, Sequence[str]]) -> str:
    return _hash({"view": 1, "units": [[n, session_key(cfg, n), list(r)] for n, r in units.items()]})


def dataset_dir(data_cfg: Mapping, sessions: Sequence[str] | None = None, regions: Sequence[str] | None = None) -> Path:
    """The dataset root :func:`~bevpr.data.synthetic.ensure_synthetic` returns for this request (not rendered)."""
    cfg = synthetic_config(data_cfg)
    units = requested_units(data_cfg, cfg, sessions, regions)
    return world_dir(data_cfg, cfg) / "views" / view_key(cfg, units)
