"""``cpu_allocator``: glibc keeps freed large blocks (no page faults on reuse); bad values are named."""

from __future__ import annotations

import json
import platform
import subprocess
import sys
import textwrap

import pytest

from bevpr import allocator
from bevpr.errors import ConfigError

# A step shaped like the training's polar-BEV work (16 x 128 x 40 x 120 fp32: 39 MB, above glibc's largest
# dynamic mmap threshold, 32 MB): elementwise product, FFT magnitude, reduction; ten rounds, the minor page
# faults of rounds 3-9 counted. glibc's default maps and unmaps every large temporary, so each round faults all
# of them in again; with reuse the heap settles after a round or two (a later round may still grow it once).
_PROBE = textwrap.dedent(
    """
    import json, resource, sys, torch
    from bevpr.allocator import configure_cpu_allocator, release_for_inference
    mode, _, then = sys.argv[1].partition("+")
    msg = configure_cpu_allocator(mode)
    x = torch.randn(16, 128, 40, 120)
    def step():
        y = x * 2.0
        z = torch.fft.rfft(y, dim=-1).abs()
        return float((y[..., :61] * z).sum(1).mean())
    def faults():
        return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    if then == "release":  # a training's worth of reuse first, then what train.py does before the test
        for _ in range(3):
            step()
        msg = release_for_inference()
    per_round = []
    for _ in range(10):
        f0 = faults()
        step()
        per_round.append(faults() - f0)
    print(json.dumps({"faults": sum(per_round[3:]), "per_round": per_round, "msg": msg}))
    """
)


def _faults(mode: str) -> dict:
    out = subprocess.run([sys.executable, "-c", _PROBE, mode], capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt thresholds are glibc's")
def test_reuse_removes_the_page_faults_of_reallocated_large_tensors():
    system, reuse = _faults("system"), _faults("reuse")
    pages = 7 * (39321600 // 4096)  # rounds 3-9, at least the 39 MB product y of each round, in 4 KB pages
    assert system["faults"] >= pages, system  # glibc's default: every large temporary is a fresh mmap
    assert reuse["faults"] < 0.25 * system["faults"], (reuse, system)  # reused from the heap
    assert "glibc keeps freed blocks" in reuse["msg"]


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt thresholds are glibc's")
def test_reuse_still_holds_after_release_for_inference():
    """What train.py does before the test: the test's own large temporaries are still reused from the heap
    (few page faults, as under plain reuse), not mapped afresh for every batch."""
    system, released = _faults("system"), _faults("reuse+release")
    assert released["faults"] < 0.25 * system["faults"], (released, system)
    assert "heap trimmed for the test" in released["msg"] and "reuse thresholds kept" in released["msg"]


# A training's freed working set (3 x 256 MB, touched, so resident; under the 1 GiB trim threshold, so reuse keeps
# it in the heap), then the resident size read from /proc/self/statm, with or without release_for_inference
_TRIM_PROBE = textwrap.dedent(
    """
    import json, os, sys, torch
    from bevpr.allocator import configure_cpu_allocator, release_for_inference

    def resident():
        return int(open("/proc/self/statm").read().split()[1]) * os.sysconf("SC_PAGE_SIZE")

    configure_cpu_allocator("reuse")
    blocks = [torch.ones(64 * 2**20) for _ in range(3)]
    held = resident()
    del blocks
    msg = release_for_inference() if sys.argv[1] == "release" else ""
    print(json.dumps({"held": held, "after": resident(), "msg": msg}))
    """
)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="malloc_trim is glibc's")
def test_release_for_inference_returns_the_freed_heap():
    """Under reuse the freed training blocks stay resident; release_for_inference gives them back (so the
    test does not stack on the training's working set), and its log line says how much."""

    def probe(mode: str) -> dict:
        out = subprocess.run([sys.executable, "-c", _TRIM_PROBE, mode], capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    freed = 3 * 64 * 2**20 * 4
    kept, released = probe("reuse"), probe("release")
    assert kept["after"] > kept["held"] - 0.25 * freed, kept  # reuse alone: still resident
    assert released["after"] < released["held"] - 0.75 * freed, released  # trimmed: back to the system
    assert "resident" in released["msg"] and " -> " in released["msg"], released


def test_unknown_value_names_the_key():
    with pytest.raises(ConfigError, match=r"cpu_allocator='fast'.*reuse, system"):
        allocator.configure_cpu_allocator("fast")


def test_system_and_non_glibc_leave_malloc_alone(monkeypatch):
    def no_libc(*a, **k):
        raise AssertionError("mallopt must not be called")

    monkeypatch.setattr(allocator.ctypes, "CDLL", no_libc)
    assert "default" in allocator.configure_cpu_allocator("system")
    monkeypatch.setattr(allocator.platform, "libc_ver", lambda: ("", ""))
    assert "default" in allocator.configure_cpu_allocator(None)  # None (a config without the key): system
    assert "not glibc" in allocator.configure_cpu_allocator("reuse")
