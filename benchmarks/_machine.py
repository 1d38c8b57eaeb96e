"""What every benchmark prints about the machine it ran on, and how it summarises rounds.

Figures that depend on the CPU mean little without it: each benchmark's JSON
carries ``machine()`` (CPU model, cores available, whether the CPU has SHA
extensions, load average) and gives its results as ratios to a baseline
measured in the same run, in interleaved rounds, with their spread.
"""

from __future__ import annotations

import os
import platform
import statistics
from typing import Any


def _cpuinfo() -> tuple[str, set[str]]:
    model = platform.processor() or platform.machine()
    flags: set[str] = set()
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and model in ("", platform.machine(), platform.processor()):
                    model = value.strip()
                elif key in ("flags", "Features") and not flags:
                    flags = set(value.split())
    except OSError:
        pass
    return model, flags


def machine() -> dict[str, Any]:
    """CPU model, cores available to this process, SHA extensions, and the load average."""
    model, flags = _cpuinfo()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {
        "cpu": model,
        "cores": cores,
        "sha_extensions": bool(flags & {"sha_ni", "sha2"}),
        "avx2": "avx2" in flags,
        "load_average": [round(x, 2) for x in load],
    }


def spread(values: list[float], digits: int = 3) -> dict[str, float]:
    """Median, lowest and highest of a benchmark's rounds."""
    return {
        "median": round(statistics.median(values), digits),
        "min": round(min(values), digits),
        "max": round(max(values), digits),
        "rounds": len(values),
    }
