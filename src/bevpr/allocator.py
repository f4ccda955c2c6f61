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
import os
import platform
from pathlib import Path

from bevpr.errors import ConfigError

log = logging.getLogger(__name__)

CHOICES = ("reuse", "system")
# glibc's mallopt parameter numbers (malloc.h)
_M_TRIM_THRESHOLD = -1
_M_MMAP_THRESHOLD = -3
# Blocks up to 1 GiB come from the heap; up to 1 GiB of free heap top is kept. Larger than any tensor of the
# CPU recipes, small enough that a one-off huge buffer (a map's descriptor matrix) still goes back to the OS.
REUSE_BYTES = 1 << 30


def _glibc() -> tuple[ctypes.CDLL | None, str | None]:
    """(glibc loaded, None) on glibc; (None, the C library's name) elsewhere, where nothing is loaded."""
    libc_name, _ = platform.libc_ver()
    if libc_name != "glibc":
        return None, libc_name or "unknown C library"
    return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6"), None


def _set_thresholds(nbytes: int) -> tuple[str | None, bool]:
    """Set glibc's mmap and trim thresholds to ``nbytes`` -> (the C library's name if it is not glibc, else
    None; whether glibc accepted both). Nothing is called off glibc."""
    libc, other = _glibc()
    if libc is None:
        return other, False
    ok = libc.mallopt(_M_MMAP_THRESHOLD, nbytes) == 1 and libc.mallopt(_M_TRIM_THRESHOLD, nbytes) == 1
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


def _resident_bytes() -> int | None:
    """This process's resident memory now (``/proc/self/statm``), or None where that file does not exist."""
    try:
        return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        return None


def release_for_inference() -> str:
    """After training with ``reuse``: give the heap's free memory back to the system (``malloc_trim(0)``: the
    free top of the heap and, since glibc 2.8, the free pages inside it), keeping ``reuse``'s thresholds, so the
    test still reuses its own freed blocks instead of page-faulting a fresh ``mmap`` for each one. Returns what
    was done, for the log; a no-op off glibc.

    Why trim and keep (docs/performance.md, "The CPU allocator"): setting glibc's 128 KiB thresholds back for
    the test, as this call did until 2026-12-22, made the test page-fault every large temporary again: two
    vanilla fusion trainings tested in 96 and 88 s that way, against 80 and 74 s with trim only, whose runs
    peaked 0.1 GB higher (in the training). The heap growth it was added against (17.6 GB in a test that kept
    the polar BEVs) was measured while the recall callback still kept them as per-batch chunks plus their
    concatenation; with its single buffer, the same test under trim only peaked at 8.0 GB."""
    libc, other = _glibc()
    if libc is None:
        return f"cpu_allocator: not glibc ({other}); nothing to release"
    before = _resident_bytes()
    libc.malloc_trim(0)
    after = _resident_bytes()
    freed = "" if before is None or after is None else f": resident {before / 2**30:.2f} -> {after / 2**30:.2f} GB"
    return f"cpu_allocator: heap trimmed for the test{freed} (reuse thresholds kept)"


def apply_from_config(cfg) -> str:
    """``configure_cpu_allocator(cfg.cpu_allocator)`` and log the outcome (training, evaluation)."""
    msg = configure_cpu_allocator(cfg.get("cpu_allocator") if cfg is not None else None)
    log.info(msg)
    return msg
