"""What machine a benchmark ran on, for the documents the tools write (no torch import)."""
from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The processor's model name from /proc/cpuinfo, else what the platform module says."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def system() -> str:
    return f"{platform.system()} {platform.release()}"


def describe() -> str:
    """'<cpu>, <n> cores, <system>'."""
    return f"{cpu_model()}, {os.cpu_count()} cores, {system()}"
