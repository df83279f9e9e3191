"""What this machine offers training, and the precision `auto` resolves to on it.

bfloat16 autocast pays only where the hardware has native bf16 matmuls: on a CPU with AVX512-BF16 or AMX
it ran mini-cogact's pretrain at 1.55x float32's steps/s, on an AVX2-only CPU at 0.10x (bench/train_speed.py).
So `auto` is bfloat16 exactly where torch reports native bf16 (or a CUDA device supports it), else float32.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Capability:
    cpu: str            # torch.backends.cpu.get_cpu_capability(): DEFAULT, AVX2, AVX512, ...
    avx512_bf16: bool
    amx: bool
    cuda_bf16: bool

    def native_bf16(self, device: str) -> bool:
        return self.cuda_bf16 if device == "cuda" else self.avx512_bf16 or self.amx


def capability() -> Capability:
    """Probe the CPU (and CUDA, when there is one) through torch."""
    return Capability(cpu=torch.backends.cpu.get_cpu_capability(),
                      avx512_bf16=bool(torch.cpu._is_avx512_bf16_supported()),
                      amx=bool(torch.cpu._is_amx_tile_supported()),
                      cuda_bf16=bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported()))


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """float32 | bfloat16 as given; `auto`: bfloat16 where `device` has native bf16, else float32."""
    if precision != "auto":
        return precision
    return "bfloat16" if capability().native_bf16(device) else "float32"


def describe(device: str = "cpu") -> str:
    """One line for `gift info`: the capability and what `auto` picks."""
    cap = capability()
    return (f"cpu capability {cap.cpu}, avx512_bf16={cap.avx512_bf16}, amx={cap.amx}, cuda_bf16={cap.cuda_bf16}: "
            f"precision auto -> {resolve_precision('auto', device)} on {device}")
