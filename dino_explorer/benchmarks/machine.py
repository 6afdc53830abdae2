"""What machine a benchmark ran on: CPU model, cores, SIMD flags, memory, library versions."""

from __future__ import annotations

import importlib.metadata
import os
import platform
from dataclasses import dataclass, field
from pathlib import Path

#: Instruction-set flags that change inference speed (x86 ``flags`` / ARM ``Features``).
SIMD_FLAGS = (
    "sse4_2",
    "avx",
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
    "neon",
    "asimd",
    "asimddp",
    "asimdhp",
    "sve",
    "i8mm",
    "bf16",
)
_DISTS = ("numpy", "onnxruntime", "torch", "opencv-python-headless", "av", "pymavlink", "transformers")


@dataclass(frozen=True)
class MachineInfo:
    cpu_model: str
    arch: str
    logical_cpus: int
    usable_cpus: int
    simd_flags: tuple[str, ...]
    memory_gib: float
    os: str
    python: str
    versions: dict[str, str] = field(default_factory=dict)
    load_avg_1m: float = 0.0

    def lines(self) -> list[str]:
        v = ", ".join(f"{k} {val}" for k, val in self.versions.items())
        return [
            f"machine: {self.cpu_model} ({self.arch}), {self.logical_cpus} logical CPUs "
            f"({self.usable_cpus} usable), {self.memory_gib:.1f} GiB RAM, load(1m) {self.load_avg_1m:.2f}",
            f"SIMD flags: {' '.join(self.simd_flags) or 'none detected'}",
            f"software: {self.os}, Python {self.python}; {v}",
        ]


def parse_cpuinfo(text: str) -> tuple[str, tuple[str, ...]]:
    """``/proc/cpuinfo`` text -> (model name, inference-relevant flags in :data:`SIMD_FLAGS` order)."""
    model, flags = "", set[str]()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip().lower()
        if not model and key in ("model name", "hardware", "cpu model", "processor") and not value.strip().isdigit():
            model = value.strip()
        if key in ("flags", "features") and not flags:
            flags = set(value.split())
    return model, tuple(f for f in SIMD_FLAGS if f in flags)


def _memory_gib() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    except (ValueError, OSError, AttributeError):
        return 0.0


def machine_info() -> MachineInfo:
    cpuinfo = Path("/proc/cpuinfo")
    model, flags = parse_cpuinfo(cpuinfo.read_text()) if cpuinfo.is_file() else ("", ())
    versions: dict[str, str] = {}
    for dist in _DISTS:
        try:
            versions[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count() or 1
    return MachineInfo(
        cpu_model=model or platform.processor() or "unknown CPU",
        arch=platform.machine(),
        logical_cpus=os.cpu_count() or 1,
        usable_cpus=usable,
        simd_flags=flags,
        memory_gib=_memory_gib(),
        os=f"{platform.system()} {platform.release()}",
        python=platform.python_version(),
        versions=versions,
        load_avg_1m=os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0,
    )
