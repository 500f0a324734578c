"""The machine line every benchmark prints (shared by the bench scripts)."""

from __future__ import annotations

import os
import platform
from pathlib import Path


def describe_machine(*extras: str) -> str:
    """CPU model, core count and Python version, then ``extras`` (library versions, OS)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return ", ".join([cpu, f"{os.cpu_count()} cores", f"Python {platform.python_version()}", *extras])
