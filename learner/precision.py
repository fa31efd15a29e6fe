"""Numeric precision of the networks' passes: float32, or bfloat16 autocast where the hardware has it.

Under ``torch.autocast(dtype=torch.bfloat16)`` the matmuls and their gradients run in bfloat16 while the
weights, the optimiser state, the losses and every reduction stay float32 (mixed precision). On a CPU
with native bf16 dot products (AVX512-BF16 or AMX) a bf16 matmul runs 4-5x the float32 rate; on one
without them it is emulated and slower than float32, so ``auto`` decides from the CPU's own flags at
start-up (the CPU model changes between machines). Where bf16 changes results, and by how much, is
tested in tests/learner/test_precision.py and written in docs/PERFORMANCE.md.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from learner.train_config import Precision

__all__ = ["Precision", "autocast", "float32", "native_bf16", "resolve"]


def native_bf16(device: torch.device) -> bool:
    """The device has native bfloat16 matmuls."""
    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type != "cpu":
        return False
    cpu = torch.cpu
    checks = [getattr(cpu, name, None) for name in ("_is_avx512_bf16_supported", "_is_amx_tile_supported")]
    return any(bool(check()) for check in checks if check is not None)


def resolve(precision: Precision, device: torch.device) -> Precision:
    """``precision`` with AUTO decided for ``device`` (FP32 or BF16)."""
    if precision is Precision.AUTO:
        return Precision.BF16 if native_bf16(device) else Precision.FP32
    return precision


@contextlib.contextmanager
def autocast(precision: Precision, device: torch.device) -> Iterator[None]:
    """The network passes inside run in ``precision`` (resolved: FP32 or BF16) on ``device``."""
    if precision is Precision.BF16:
        with torch.autocast(device.type, dtype=torch.bfloat16):
            yield
    else:
        yield


def float32(module: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """``module(x)`` in float32 even inside an autocast region.

    For the output heads (Q-values, logits, values, the mixer): under bf16 a head's output would carry
    bf16's 8-bit mantissa, a rounding of 0.03-0.06 at the returns' scale of 5-10, against advantages of
    0.07 (docs/PERFORMANCE.md); a float32 head keeps it at float32's, for a few per cent of the matmuls.
    Outside autocast this is ``module(x)``.
    """
    with torch.autocast(x.device.type, enabled=False):
        return module(x.float())
