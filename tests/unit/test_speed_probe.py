"""The GEMM speed probe that benchmarks record beside their timings (bevpr.speed_probe)."""

from __future__ import annotations

import itertools
import json

import pytest
import torch

from bevpr import speed_probe


def test_rate_is_flops_over_the_timed_products():
    # a fake clock: start at 10 s, then each product "takes" 0.2 s; with seconds=0.5 the loop stops after the
    # third product (0.6 s elapsed), so the rate is 3 products of 2 n^3 flops over 0.6 s
    clock = itertools.count(start=10.0, step=0.2)
    rate = speed_probe.gemm_gflops(torch.float32, size=64, seconds=0.5, timer=lambda: next(clock))
    assert rate == pytest.approx(3 * 2 * 64**3 / 0.6 / 1e9)


@pytest.mark.parametrize("size, seconds", [(0, 0.5), (64, 0.0), (64, -1.0)])
def test_bad_arguments_are_refused_with_their_values(size, seconds):
    with pytest.raises(ValueError, match=f"size={size}, seconds={seconds}"):
        speed_probe.gemm_gflops(torch.float32, size=size, seconds=seconds)


def test_cli_writes_every_probe_and_the_ratio_is_consistent(tmp_path, monkeypatch):
    rates = iter([100.0, 300.0, 50.0, 25.0])  # fp32, bf16 of the first probe, then of the second
    monkeypatch.setattr(speed_probe, "gemm_gflops", lambda dtype, size, seconds: next(rates))
    out = tmp_path / "probe.json"
    assert speed_probe.main(["--repeats", "2", "--size", "32", "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert [(p["fp32_gflops"], p["bf16_gflops"], p["bf16_over_fp32"]) for p in doc["probes"]] == [
        (100.0, 300.0, 3.0),
        (50.0, 25.0, 0.5),
    ]
    assert doc["probes"][0]["size"] == 32 and "--repeats 2" in doc["command"]
    assert speed_probe.describe(doc["probes"][0]) == "fp32 100 GFLOP/s, bf16 300 (3.0x)"


def test_cli_refuses_zero_repeats(capsys):
    with pytest.raises(SystemExit):
        speed_probe.main(["--repeats", "0"])
    assert "--repeats must be >= 1; got 0" in capsys.readouterr().err
