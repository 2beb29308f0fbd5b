"""The machine a timing was taken on, as the benchmarks print it beside their figures."""

from __future__ import annotations

import os
import platform
from pathlib import Path

__all__ = ["cpu_model"]


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """``lscpu``'s model name, whether it has AVX-512, and the CPUs this process may use,
    e.g. "Intel(R) Xeon(R) Processor, AVX-512, 2 CPUs"; the platform's name off Linux."""
    try:
        lines = cpuinfo.read_text().splitlines()
    except OSError:
        lines = []
    fields = dict(line.split(":", 1) for line in lines if ":" in line)
    fields = {key.strip(): value.strip() for key, value in fields.items()}
    name = fields.get("model name") or platform.processor() or platform.machine()
    avx512 = "avx512f" in fields.get("flags", "").split()
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{name}, {'AVX-512' if avx512 else 'no AVX-512'}, {cpus} CPUs"
