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


def cpu_seconds() -> dict:
    """Machine-wide CPU seconds since boot from /proc/stat (summed over cores): busy
    (user + nice + system + irq + softirq) and steal (time the hypervisor ran something else
    while this VM wanted a core). Empty where /proc/stat is missing."""
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return {}
    hz = os.sysconf("SC_CLK_TCK")
    user, nice, system, _idle, _iowait, irq, softirq, steal = (v + [0] * 8)[:8]
    return {"busy_s": (user + nice + system + irq + softirq) / hz, "steal_s": steal / hz}


def cpu_delta(before: dict, after: dict) -> dict:
    """after - before of two cpu_seconds() readings."""
    return {k: after[k] - before[k] for k in before if k in after}
