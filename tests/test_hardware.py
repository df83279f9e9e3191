"""`precision: auto`: bfloat16 only where the CPU (or CUDA) has native bf16, float32 on an AVX2-only CPU.

The CPU cannot be swapped in a test, so the first tests set what torch reports about it; the last one checks
the real machine's choice against the kernel's own CPU flags (/proc/cpuinfo), read independently of torch."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from typer.testing import CliRunner

from gift_core.hardware import capability, resolve_precision


def report(monkeypatch, cpu: str, avx512_bf16: bool = False, amx: bool = False, cuda_bf16: bool = False) -> None:
    """Make torch report this CPU (and CUDA device)."""
    monkeypatch.setattr(torch.backends.cpu, "get_cpu_capability", lambda: cpu)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: avx512_bf16)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: amx)
    monkeypatch.setattr(torch.cuda, "is_available", lambda: cuda_bf16)
    monkeypatch.setattr(torch.cuda, "is_bf16_supported", lambda *args, **kwargs: cuda_bf16)


def test_auto_is_float32_on_an_avx2_cpu(monkeypatch):
    report(monkeypatch, "AVX2")
    assert capability().cpu == "AVX2"
    assert resolve_precision("auto") == "float32"
    report(monkeypatch, "AVX512")   # AVX-512 without its BF16 extension: no native bf16 either
    assert resolve_precision("auto") == "float32"


@pytest.mark.parametrize("flags", [{"avx512_bf16": True}, {"amx": True}, {"avx512_bf16": True, "amx": True}])
def test_auto_is_bfloat16_where_the_cpu_has_native_bf16(monkeypatch, flags):
    report(monkeypatch, "AVX512", **flags)
    assert resolve_precision("auto") == "bfloat16"
    assert resolve_precision("auto", "cuda") == "float32"   # no CUDA device reported


def test_auto_follows_cuda_bf16_on_cuda_and_explicit_choices_stand(monkeypatch):
    report(monkeypatch, "AVX2", cuda_bf16=True)
    assert resolve_precision("auto", "cuda") == "bfloat16" and resolve_precision("auto", "cpu") == "float32"
    assert resolve_precision("bfloat16") == "bfloat16" and resolve_precision("float32", "cuda") == "float32"


def test_this_machine_resolves_as_its_cpu_flags_say():
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        pytest.skip("no /proc/cpuinfo")
    flags = set(next(line for line in cpuinfo.read_text().splitlines() if line.startswith("flags")).split())
    native = bool({"avx512_bf16", "amx_tile"} & flags)
    assert capability().avx512_bf16 == ("avx512_bf16" in flags) and capability().amx == ("amx_tile" in flags)
    expected_cuda = torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    assert resolve_precision("auto") == ("bfloat16" if native else "float32")
    assert resolve_precision("auto", "cuda") == ("bfloat16" if expected_cuda else "float32")


def test_gift_info_prints_the_capability_and_the_choice(monkeypatch):
    from tasks.cli import app

    report(monkeypatch, "AVX2")
    result = CliRunner().invoke(app, ["info"])
    assert result.exit_code == 0, result.output
    assert "cpu capability AVX2, avx512_bf16=False, amx=False" in result.output
    assert "precision auto -> float32 on cpu" in result.output and "pretrain.precision=auto" in result.output
