"""Whether this machine computes bfloat16 in hardware, so a bf16 autocast is worth turning on.

On a CPU, PyTorch's bf16 matmuls and convolutions run on the avx512_bf16 or AMX units when
the CPU has them, and are emulated otherwise: measured on this project's machines, the cpu
preset's training ran 1.19-1.30x faster than fp32 on an AMD EPYC with avx512_bf16 (reach,
5,000 env steps, three seeds), and a paper-size iteration took 3.6x fp32's time on a Xeon
without the units
(docs/RESULTS.md). `bf16_units(device)` answers for one device: CUDA from the driver, the CPU
from the flags the kernel reports (Linux; elsewhere it answers False, the safe side), and
`resolve_bf16("auto" | bool, device)` turns a bf16 setting into the bool a config takes.
"""

from __future__ import annotations

from pathlib import Path

CPU_BF16_FLAGS = ("avx512_bf16", "amx_bf16")
BF16_CHOICES = ("auto", "on", "off")


def cpu_flags(cpuinfo: str | None = None) -> set[str]:
    """The CPU feature flags of /proc/cpuinfo (or of the text given); empty when unreadable."""
    if cpuinfo is None:
        try:
            cpuinfo = Path("/proc/cpuinfo").read_text()
        except OSError:
            return set()
    for line in cpuinfo.splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() in ("flags", "Features"):
            return set(value.split())
    return set()


def cpu_bf16_units(cpuinfo: str | None = None) -> bool:
    """True when the CPU reports avx512_bf16 or AMX bf16."""
    return bool(cpu_flags(cpuinfo) & set(CPU_BF16_FLAGS))


def bf16_units(device: str = "cpu") -> bool:
    """Whether `device` ("cpu", "cuda", "cuda:N") computes bf16 in hardware."""
    if str(device).startswith("cuda"):
        import torch

        return bool(torch.cuda.is_available() and torch.cuda.is_bf16_supported())
    return cpu_bf16_units()


def resolve_bf16(setting: str | bool, device: str = "cpu") -> bool:
    """"auto" -> `bf16_units(device)`; "on"/True -> True; "off"/False -> False."""
    if isinstance(setting, bool):
        return setting
    if setting == "auto":
        return bf16_units(device)
    if setting in ("on", "off"):
        return setting == "on"
    raise ValueError(f"bf16 must be one of {', '.join(BF16_CHOICES)}, got {setting!r}")
