"""The machine description every benchmark writes into its JSON (shared by the bench scripts)."""
from __future__ import annotations

import os
import platform


def cpu_model() -> str:
    """CPU model name from /proc/cpuinfo ('unknown' where there is none)."""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def machine(**extra) -> dict:
    """platform, python, cpu, cores and the load average at start, plus `extra` fields."""
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu_model(),
            "cores": os.cpu_count(), "loadavg_start": os.getloadavg(), **extra}
