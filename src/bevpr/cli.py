"""What every console entry point shares: where the configs are, and how user errors are reported.

Configs: the ``conf/`` folder of a source checkout when bevpr runs from one (``pip install -e .``,
``PYTHONPATH=src``), else the copy shipped inside the installed package (``pkg://bevpr.conf``). Add your
own config folder in front of them with Hydra's ``--config-dir DIR`` (e.g. ``DIR/data/my_rig.yaml`` makes
``data=my_rig`` available) or ``hydra.searchpath=[file:///abs/dir]`` (docs/configuration.md).

Errors: :func:`run_cli` runs an entry point and turns the errors a user causes (a bad path, a corrupt or
foreign file, a config mistake, bad data) into one line ``<prog>: error: <message naming the file or key>``
on stderr and exit status 2, without a traceback. Anything else is a bug and keeps its full traceback.
``BEVPR_DEBUG=1`` (or Hydra's ``HYDRA_FULL_ERROR=1``) keeps the traceback for user errors too.
"""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bevpr.errors import UserError

DEBUG_ENV = "BEVPR_DEBUG"
EXIT_USER_ERROR = 2


def config_path() -> str:
    """The Hydra ``config_path`` of the entry points: the checkout's ``conf/`` (absolute) or ``pkg://bevpr.conf``."""
    here = Path(__file__).resolve().parent
    checkout = here.parents[1] / "conf"  # <repo>/src/bevpr/cli.py -> <repo>/conf
    if not (here / "conf" / "train.yaml").is_file() and (checkout / "train.yaml").is_file():
        return str(checkout)
    return "pkg://bevpr.conf"  # installed from a wheel: conf/ ships as the package bevpr.conf


CONFIG_PATH = config_path()


def _env_on(name: str) -> bool:
    return os.environ.get(name, "").strip().lower() not in ("", "0", "false", "no")


def _user_error_types() -> tuple[type[BaseException], ...]:
    from bevpr.data.format import PlaceDatasetError

    types: list[type[BaseException]] = [
        UserError,
        PlaceDatasetError,
        FileNotFoundError,
        NotADirectoryError,
        IsADirectoryError,
        PermissionError,
    ]
    try:  # checkpoint and map errors of the inference package
        from bevpr.inference.errors import LocalizeError

        types.append(LocalizeError)
    except ImportError:  # pragma: no cover - the package is part of bevpr
        pass
    return tuple(types)


def _text(e: BaseException) -> str:
    msg = str(e) or type(e).__name__
    if isinstance(e, OSError) and e.filename and str(e.filename) not in msg:
        msg = f"{e.filename}: {msg}"
    if "\nOriginal Traceback" in msg:  # re-raised from a DataLoader worker: the worker's own last line
        last = msg.rstrip().splitlines()[-1]
        msg = last.split(": ", 1)[1] if ": " in last else last
    return msg.strip()


def user_error_message(e: BaseException) -> str | None:
    """The one-line message for an error the user caused, or None for a bug (which keeps its traceback)."""
    from hydra.errors import HydraException, InstantiationException
    from omegaconf.errors import OmegaConfBaseException

    if isinstance(e, _user_error_types()):
        return _text(e)
    if isinstance(e, InstantiationException):
        cause = e.__cause__
        if cause is not None and user_error_message(cause) is not None:
            return user_error_message(cause)
        # unknown or missing constructor arguments are config mistakes; other failures inside a constructor are bugs
        return _text(e) if isinstance(cause, TypeError) else None
    if isinstance(e, (HydraException, OmegaConfBaseException)):  # composition, overrides, interpolations
        msg = _text(e)
        if isinstance(e.__cause__, OmegaConfBaseException) and str(e.__cause__) not in msg:
            msg += "\n" + _text(e.__cause__)
        return msg
    return None


def _report(prog: str, e: BaseException) -> None:
    """Exit with a one-message report if ``e`` is a user error (and no debug switch is on); else return."""
    if _env_on(DEBUG_ENV) or (_env_on("HYDRA_FULL_ERROR") and not _env_on(_OURS)):
        return
    msg = user_error_message(e)
    if msg is None:
        return
    noise = ("object_type=", "reference_type=")  # OmegaConf internals; full_key (the key) stays
    lines = [line for line in msg.splitlines() if not line.strip().startswith(noise)] or [msg]
    print(f"{prog}: error: {lines[0]}", *(f"  {line}" for line in lines[1:]), sep="\n", file=sys.stderr)
    print(f"{prog}: (set {DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
    raise SystemExit(EXIT_USER_ERROR) from None


_OURS = "_BEVPR_SET_HYDRA_FULL_ERROR"  # HYDRA_FULL_ERROR was set by run_cli, not by the user


def hydra_entry(prog: str, config_name: str) -> Callable:
    """``@hydra_entry("bevpr-train", "train")`` on a task function ``task(cfg)``: ``hydra.main`` with the
    shipped configs (:data:`CONFIG_PATH`), and errors raised inside the job reported like :func:`run_cli`'s
    (before Hydra prints its own job-failure line). The primary config pins ``hydra.job.name``."""
    import hydra

    def deco(task: Callable) -> Callable:
        @functools.wraps(task)
        def guarded(cfg):
            try:
                return task(cfg)
            except Exception as e:  # noqa: BLE001 - user errors exit here; anything else is re-raised
                _report(prog, e)
                raise

        return hydra.main(version_base="1.3", config_path=CONFIG_PATH, config_name=config_name)(guarded)

    return deco


def run_cli(prog: str, main: Callable[[], Any]) -> Any:
    """Run a console entry ``main()`` (a :func:`hydra_entry` function, or any other) and report user errors:
    ``<prog>: error: ...`` on stderr and exit status 2; a bug propagates with its traceback.

    Hydra is asked to re-raise composition errors (``HYDRA_FULL_ERROR``), so that unknown keys, missing
    options and bad overrides are reported the same way.
    """
    ours = "HYDRA_FULL_ERROR" not in os.environ
    if ours:
        os.environ["HYDRA_FULL_ERROR"] = "1"
        os.environ[_OURS] = "1"
    try:
        return main()
    except Exception as e:  # noqa: BLE001 - user errors exit here; anything else is re-raised
        _report(prog, e)
        raise
    finally:
        if ours:
            os.environ.pop("HYDRA_FULL_ERROR", None)
            os.environ.pop(_OURS, None)
