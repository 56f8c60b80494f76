"""Resolve ``--device auto|cpu|cuda`` once, at the entry point; library code follows its inputs."""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

from reloc.errors import InputError

if TYPE_CHECKING:  # torch is imported inside the functions so that building the CLI parser stays light
    import torch

DEVICE_CHOICES = ("auto", "cpu", "cuda")


def resolve_device(name: str | torch.device = "auto") -> torch.device:
    """``auto`` picks CUDA when a GPU is usable, else CPU; ``cuda`` without a GPU is an InputError."""
    import torch

    if isinstance(name, torch.device):
        return name
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise InputError("--device cuda: no CUDA device is available (torch.cuda.is_available() is False)")
    try:
        return torch.device(name)
    except RuntimeError as exc:
        raise InputError(f"--device {name!r}: expected one of {', '.join(DEVICE_CHOICES)}") from exc


@functools.cache
def _cpu_flags() -> frozenset[str]:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("flags"):
                    return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def bf16_is_fast(device: torch.device) -> bool:
    """Whether bf16 matrix work is native here (CPU: AVX-512 BF16 or AMX through oneDNN; CUDA: Ampere+).

    Without native support bf16 is emulated and slower than fp32, so ``--precision auto`` keeps fp32.
    """
    import torch

    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu" or not torch.backends.mkldnn.is_available():
        return False
    return bool({"avx512_bf16", "amx_bf16"} & _cpu_flags())
