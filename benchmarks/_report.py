"""What every benchmark script shares: the machine's description and the RESULTS.md append."""

from __future__ import annotations

import os
import platform
from pathlib import Path

RESULTS = Path(__file__).with_name("RESULTS.md")


def cpu_model() -> str:
    """The CPU model name from /proc/cpuinfo (or the platform's processor string)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> str:
    return f"{os.cpu_count()} cores, {cpu_model()}"


def publish(lines: list[str]) -> None:
    """Print a markdown section and append it to benchmarks/RESULTS.md."""
    text = "\n".join(lines) + "\n"
    print(text)
    with RESULTS.open("a") as fh:
        fh.write("\n" + text)
