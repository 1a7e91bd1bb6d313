"""Mixed precision for the gradient steps: the loss forward under ``torch.autocast`` in bfloat16
where the hardware computes bf16 natively, float32 elsewhere.

The parameters, their gradients and the optimiser state stay float32 (bf16 keeps float32's
exponent range, so no loss scaling is needed); autocast runs the matrix products in bf16, and the
element-wise operations after them (activations, the GRU's gates) then run on their bf16 results.
Native bf16 means a CUDA GPU of compute capability 8.0 or later, or a CPU with AVX512-BF16 or AMX
(``avx512_bf16``, ``amx_bf16`` in its flags) that torch uses at its AVX-512 level; elsewhere bf16
is emulated and slower than float32. Native is not always faster for these small networks
(``docs/scaling.md``): measure before switching it on.
"""

from __future__ import annotations

from contextlib import AbstractContextManager, nullcontext
from pathlib import Path

import torch

__all__ = ["PRECISIONS", "native_bf16", "autocast_dtype", "autocast"]

#: The values of a recipe's ``optim.precision``.
PRECISIONS = ("auto", "fp32", "bf16")


def _cpu_flags() -> set[str]:
    cpuinfo = Path("/proc/cpuinfo")
    if not cpuinfo.exists():
        return set()
    for line in cpuinfo.read_text().splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def native_bf16(device: torch.device | str = "cpu") -> bool:
    """Whether ``device`` computes bf16 matrix products in hardware (not emulated)."""
    device = torch.device(device)
    if device.type == "cuda":  # Ampere (8.0) and later; torch's is_bf16_supported() counts emulation too
        return torch.cuda.is_available() and torch.cuda.get_device_capability(device)[0] >= 8
    if device.type != "cpu":
        return False
    return torch.backends.cpu.get_cpu_capability().startswith("AVX512") and bool(
        _cpu_flags() & {"avx512_bf16", "amx_bf16"})


def autocast_dtype(precision: str, device: torch.device | str = "cpu") -> torch.dtype | None:
    """The autocast dtype for a recipe's ``optim.precision`` on ``device``: ``torch.bfloat16`` for
    ``"bf16"``, and for ``"auto"`` where :func:`native_bf16`; ``None`` (float32) for ``"fp32"``.

    Example:
        >>> autocast_dtype("fp32") is None, autocast_dtype("bf16")
        (True, torch.bfloat16)
    """
    if precision not in PRECISIONS:
        raise ValueError(f"optim.precision={precision!r}; allowed: {', '.join(PRECISIONS)}")
    if precision == "auto":
        return torch.bfloat16 if native_bf16(device) else None
    return torch.bfloat16 if precision == "bf16" else None


def autocast(dtype: torch.dtype | None, device: torch.device | str) -> AbstractContextManager:
    """``torch.autocast`` on ``device``'s type in ``dtype``; a no-op for ``None``."""
    if dtype is None:
        return nullcontext()
    return torch.autocast(device_type=torch.device(device).type, dtype=dtype)
