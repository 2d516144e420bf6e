"""Run the `sweep` console script as a real subprocess (shared by the CLI tests)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"


def sweep_command() -> list[str]:
    """The installed `sweep` script next to this interpreter, else `python -m sweep.cli`."""
    script = Path(sys.executable).with_name("sweep")
    return [str(script)] if script.exists() else [sys.executable, "-m", "sweep.cli"]


def run_sweep(
    *args: str | os.PathLike, cwd: Path, timeout: float = 120
) -> subprocess.CompletedProcess:
    """`sweep ARGS...` in ``cwd`` on the CPU; returns the completed process (text output)."""
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": path}
    return subprocess.run(
        [*sweep_command(), *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=timeout,
        check=False,
    )


def tree(path: Path) -> set[str]:
    """Every file and folder under ``path``, relative to it."""
    return {str(p.relative_to(path)) for p in path.rglob("*")}
