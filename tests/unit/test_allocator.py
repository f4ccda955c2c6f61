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


# glibc's own accounting (mallinfo2: bytes in mmapped blocks) of a fresh 256 MB tensor, larger than any free chunk
# the probe's heap holds: the heap serves it under reuse (threshold 1 GiB), a new mmap serves it after release
_MMAP_PROBE = textwrap.dedent(
    """
    import ctypes, json, sys, torch
    from bevpr.allocator import configure_cpu_allocator, release_for_inference

    class MallInfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in
                    ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                     "keepcost")]

    libc = ctypes.CDLL("libc.so.6")
    libc.mallinfo2.restype = MallInfo2
    msg = configure_cpu_allocator("reuse")
    x = torch.randn(16, 128, 40, 120)
    for _ in range(3):  # a training's worth of large temporaries first
        (x * 2.0).sum()
    if sys.argv[1] == "release":
        msg = release_for_inference()
    before = libc.mallinfo2().hblkhd
    big = torch.empty(64 * 2**20)  # 256 MB
    print(json.dumps({"mmapped_bytes": libc.mallinfo2().hblkhd - before, "msg": msg}))
    """
)


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt thresholds are glibc's")
def test_release_for_inference_maps_large_blocks_again():
    """After ``release_for_inference`` a large new block is a fresh mmap again (returned to the system when freed),
    not heap growth, so inference after a training no longer grows the training's heap. Checked with glibc's
    accounting of mmapped bytes, not page-fault counts (those vary with the kernel's state)."""

    def probe(mode: str) -> dict:
        out = subprocess.run([sys.executable, "-c", _MMAP_PROBE, mode], capture_output=True, text=True, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    size = 64 * 2**20 * 4
    released, reuse = probe("release"), probe("reuse")
    assert released["mmapped_bytes"] >= size, released
    assert reuse["mmapped_bytes"] < size, reuse
    assert "heap trimmed" in released["msg"]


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
