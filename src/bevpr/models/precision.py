"""Numeric precision of a model: ``32-true`` (fp32 everywhere) or ``bf16-mixed`` / ``16-mixed``
(autocast: convolutions and matmuls in the low-precision type, parameters and optimizer in fp32).

The setting is one config key, ``precision`` (``auto`` resolves it once, at the start of a run, and the
resolved value is what the config, the checkpoint and the results record): the same checkpoint
then runs with the same numerics on every machine. ``auto`` picks ``bf16-mixed`` where the hardware
has a native bf16 path (a CPU with AMX-BF16 or AVX512-BF16, a CUDA GPU with bf16 support) and
``32-true`` elsewhere (on a CPU without it bf16 is emulated and slower than fp32; a CUDA GPU without
bf16 gets ``16-mixed``).

Geometry and the numerically delicate steps always run in fp32 with autocast switched off
(:func:`fp32`): projection of voxel centres and anchors, deformable sampling locations and the
sampling itself, polar resampling, the DFT head's channel reduction and FFT magnitude (exact rotation
invariance), phase correlation and the yaw softmax, losses and mining distances; descriptors leave
the model in fp32.
"""

from __future__ import annotations

import contextlib
import logging
import platform
from pathlib import Path

import torch

log = logging.getLogger(__name__)

PRECISIONS = ("32-true", "bf16-mixed", "16-mixed")
_AUTOCAST_DTYPE = {"bf16-mixed": torch.bfloat16, "16-mixed": torch.float16}


def _cpuinfo(field: str, text: str | None = None) -> str | None:
    """The value of ``field`` (the whole key: ``model`` is not ``model name``) for the first CPU in
    /proc/cpuinfo, or in ``text`` where given; None where there is no such file or field."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            return None
    for line in text.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() == field:
            return value.strip()
    return None


def _cpu_flags() -> set[str]:
    """x86 feature flags of the first CPU in /proc/cpuinfo (empty where there is none)."""
    return set((_cpuinfo("flags") or "").split())


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name from /proc/cpuinfo (or the text ``cpuinfo``), with its family and model numbers
    where given (``AMD EPYC (family 23, model 1)``), else ``unknown``. Benchmarks record it: the same 2 cores
    may be an AMX machine one day and an AVX512-BF16-only one the next, and two AMD EPYCs of different
    families share one model name."""
    name = _cpuinfo("model name", cpuinfo) or "unknown"
    family, model = _cpuinfo("cpu family", cpuinfo), _cpuinfo("model", cpuinfo)
    return f"{name} (family {family}, model {model})" if family and model else name


def cpu_bf16_path() -> tuple[bool, str]:
    """Whether this CPU has a native bf16 path for oneDNN, and the reason (for the log).

    Native: AMX-BF16 tiles or AVX512-BF16 dot products (``/proc/cpuinfo`` flags ``amx_bf16``,
    ``avx512_bf16``) with oneDNN available. Without them oneDNN emulates bf16 with fp32 arithmetic.
    """
    if not torch.backends.mkldnn.is_available():
        return False, "this torch build has no oneDNN (mkldnn), so bf16 convolutions/matmuls would be emulated"
    flags = _cpu_flags()
    if "amx_bf16" in flags:
        return True, "the CPU has AMX-BF16 (oneDNN bf16 matmul/convolution tiles)"
    if "avx512_bf16" in flags:
        return True, "the CPU has AVX512-BF16 (oneDNN bf16 dot products)"
    if not flags:
        return False, f"could not read CPU flags on {platform.system()} {platform.machine()}; assuming no native bf16"
    return False, "the CPU has neither AMX-BF16 nor AVX512-BF16 (bf16 would be emulated, slower than fp32)"


def resolve_precision(requested: str | None, accelerator: str | None = "cpu") -> tuple[str, str]:
    """``(precision, reason)`` for a requested ``precision`` (``auto`` or one of :data:`PRECISIONS`).

    ``accelerator``: the trainer's (``cpu``, ``gpu``/``cuda``, ``auto``); ``auto`` means CUDA if available.
    Raises ``ValueError`` naming the key on an unknown value.
    """
    req = "auto" if requested in (None, "", "null") else str(requested)
    if req in ("bf16", "bf16-true"):
        raise ValueError(f"precision={req}: bevpr trains with mixed precision only; use precision=bf16-mixed")
    if req != "auto":
        if req not in PRECISIONS:
            raise ValueError(f"precision={req!r}: expected one of auto, {', '.join(PRECISIONS)}")
        return req, "set explicitly"
    acc = str(accelerator or "cpu").lower()
    if acc in ("gpu", "cuda") or (acc == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            return "32-true", "accelerator=gpu but no CUDA device is visible"
        if torch.cuda.is_bf16_supported():
            return "bf16-mixed", f"the GPU ({torch.cuda.get_device_name()}) supports bf16"
        return "16-mixed", f"the GPU ({torch.cuda.get_device_name()}) has no bf16: fp16 autocast with loss scaling"
    ok, why = cpu_bf16_path()
    return ("bf16-mixed" if ok else "32-true"), why


def autocast_dtype(precision: str) -> torch.dtype | None:
    """The autocast dtype of a resolved precision (None for ``32-true``)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: expected one of {', '.join(PRECISIONS)} (resolve 'auto' first)")
    return _AUTOCAST_DTYPE.get(precision)


def autocast(precision: str, device: torch.device | str):
    """Autocast context for ``precision`` on ``device`` (a no-op for ``32-true``)."""
    dtype = autocast_dtype(precision)
    device_type = torch.device(device).type
    if dtype is None:
        return contextlib.nullcontext()
    return torch.autocast(device_type, dtype=dtype)


def fp32(device: torch.device | str):
    """Context with autocast switched off on ``device``: callers also pass fp32 tensors (``x.float()``)."""
    return torch.autocast(torch.device(device).type, enabled=False)


def resolve_config_precision(cfg) -> str:
    """Replace ``cfg.precision`` (an OmegaConf config or a dict; ``auto`` or absent) by its resolved
    value, log the choice and the reason once, and return it. A config without the key gets
    ``auto``: new runs pick the machine's fast path; old checkpoints (no key) are built as ``32-true``
    by :func:`bevpr.models.build.build_place_model`."""
    trainer = cfg.get("trainer") or {}
    requested = cfg.get("precision", "auto")
    precision, why = resolve_precision(requested, trainer.get("accelerator", "cpu"))
    if requested in (None, "", "null", "auto"):
        log.info("precision=%s (auto: %s)", precision, why)
    cfg["precision"] = precision
    return precision


def as_fp32(x: torch.Tensor) -> torch.Tensor:
    """``x`` in at least fp32: bf16/fp16 -> fp32; fp32 and fp64 (tests, references) unchanged."""
    return x.float() if x.dtype in (torch.bfloat16, torch.float16) else x
