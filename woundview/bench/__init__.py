"""Benchmarks (not tests): accuracy against ground truth and seconds per stage, printed as tables.

Each benchmark is a module with a ``run_*`` function returning rows and a
``format_*`` function turning them into a Markdown table; ``woundview bench``
has one subcommand per module.  :func:`machine` describes where it ran.
"""

from __future__ import annotations

import os
import platform


def machine() -> dict[str, str]:
    """The machine a benchmark ran on, and how busy it was (timings on shared cores need this)."""
    info = {
        "cpu": platform.processor() or platform.machine(),
        "cores": str(os.cpu_count()),
        "python": platform.python_version(),
        "system": f"{platform.system()} {platform.release()}",
    }
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        info["load_1min"] = f"{os.getloadavg()[0]:.1f}"
    except OSError:
        pass
    return info
