"""The process's CPU memory allocator: let glibc reuse freed large blocks instead of page-faulting new ones.

PyTorch has no caching allocator on CPU: every tensor is ``malloc``-ed and ``free``-d. glibc serves blocks
above its mmap threshold (dynamic, at most 32 MB on 64-bit) with a fresh ``mmap`` and returns them with
``munmap``, and trims the top of its heap when more than the trim threshold is free. A training step allocates
and frees tens of such tensors (a 16-place batch's polar BEV, 16 x 128 x 40 x 120 fp32, is 39 MB, and its
gradients, spectra and temporaries are as large), so every step page-faults in hundreds of MB of zeroed pages:
about 200,000 minor faults a second in a vanilla study training here, and 23% of the CPU time of a
``make train`` in the kernel (130 s system of 567 s CPU; ``experiments/results/make_train_timing.txt``).

``cpu_allocator: reuse`` (the default of ``conf/train.yaml`` and ``conf/evaluate.yaml``) raises both thresholds
with ``mallopt`` so freed blocks stay in the heap and the next step reuses them. The cost is memory: the heap
keeps up to the largest step's working set. ``experiments/bench_allocator.py`` measures both (results:
``experiments/results/cpu_allocator.json``, ``cpu_allocator_train.json``; tables in docs/performance.md).
``system`` leaves glibc's settings as they are (its defaults, unless this process already chose ``reuse``:
mallopt has no "restore"), and is what a config without the key gets. Not glibc (macOS, musl): nothing changes,
and the log says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import platform

from bevpr.errors import ConfigError

log = logging.getLogger(__name__)

CHOICES = ("reuse", "system")
# glibc's mallopt parameter numbers (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# Blocks up to 1 GiB come from the heap; up to 1 GiB of free heap top is kept. Larger than any tensor of the
# CPU recipes, small enough that a one-off huge buffer (a map's descriptor matrix) still goes back to the OS.
REUSE_BYTES = 1 << 30


def _set_thresholds(nbytes: int) -> tuple[str | None, bool]:
    """Set glibc's mmap and trim thresholds to ``nbytes`` -> (the C library's name if it is not glibc, else
    None; whether glibc accepted both). Nothing is called off glibc."""
    libc_name, _ = platform.libc_ver()
    if libc_name != "glibc":
        return libc_name or "unknown C library", False
    libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    ok = libc.mallopt(_M_MMAP_THRESHOLD, nbytes) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, nbytes) == 1
    if nbytes < REUSE_BYTES:  # going back to small thresholds: also return what the heap holds free now
        libc.malloc_trim(0)
    return None, ok


def configure_cpu_allocator(mode: str | None) -> str:
    """Apply ``cpu_allocator`` (``reuse`` | ``system``; None means ``system``) to this process; returns what
    was done, for the log. Raises :class:`ConfigError` naming ``cpu_allocator`` for any other value.

    Process-wide and inherited by forked DataLoader workers. Call it once, before the first large tensor."""
    mode = "system" if mode in (None, "", "null") else str(mode)
    if mode not in CHOICES:
        raise ConfigError(f"cpu_allocator={mode!r}: expected one of {', '.join(CHOICES)}")
    if mode == "system":
        return "cpu_allocator=system: the C library's malloc thresholds left as they are (its defaults)"
    other, ok = _set_thresholds(REUSE_BYTES)
    if other is not None:
        return f"cpu_allocator=reuse: not glibc ({other}); allocator left as it is"
    if not ok:  # pragma: no cover - glibc accepts both values on every platform we know
        return "cpu_allocator=reuse: glibc refused mallopt; allocator left as it is"
    return (
        f"cpu_allocator=reuse: glibc keeps freed blocks up to {REUSE_BYTES >> 20} MiB in the heap "
        "(mmap and trim thresholds raised; fewer page faults, higher peak memory)"
    )


# glibc's static defaults (malloc.h: DEFAULT_MMAP_THRESHOLD_MIN, DEFAULT_TRIM_THRESHOLD)
_GLIBC_DEFAULT_BYTES = 128 * 1024


def release_for_inference() -> str:
    """After training with ``reuse``: give the heap's free memory back (``malloc_trim``) and serve large blocks
    with ``mmap`` again for what follows (the test). Under ``reuse`` the test of a fusion training grew the
    process from 5 to 17.6 GB resident (a resumed run that only tested reached 15.9 GB too), while with this
    call the same run peaked at 8.7 GB; a fresh ``bevpr.evaluate`` of the checkpoint peaks at 7.3 GB. Which
    allocations the heap failed to reuse was not traced. Inference allocates a few large blocks per batch,
    so the page faults ``reuse`` avoids cost little there. Returns what was done, for the log; a no-op off
    glibc."""
    other, _ = _set_thresholds(_GLIBC_DEFAULT_BYTES)
    if other is not None:
        return f"cpu_allocator: not glibc ({other}); nothing to release"
    return "cpu_allocator: heap trimmed and glibc's mmap / trim thresholds (128 KiB) set for the test"


def apply_from_config(cfg) -> str:
    """``configure_cpu_allocator(cfg.cpu_allocator)`` and log the outcome (training, evaluation)."""
    msg = configure_cpu_allocator(cfg.get("cpu_allocator") if cfg is not None else None)
    log.info(msg)
    return msg
