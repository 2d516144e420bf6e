"""Where a store or a trajectory came from: the command, the software, the source commit.

``attributes(command)`` gives the global attributes every output records: ``history`` (CF:
the UTC time and the full command line, --set overrides included), ``command_line``, the
versions of magpend-sweep, JAX and jaxlib, and, when the package runs from a git checkout,
``git_commit`` (with ``git_modified`` = 1 when tracked files differ from it). Versions are
read with ``importlib.metadata``: the sweep client imports no JAX (its workers do).

``command_line(argv, paths)`` writes an invocation as a shell line (``shlex.join``), with
the given paths (the config, the output) relative to the working directory when they lie
inside it, so that the record names the files the way the project refers to them.
"""

from __future__ import annotations

import datetime as _dt
import os
import shlex
import subprocess
from collections.abc import Iterable
from functools import cache
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

#: the folder holding the packages (a git work tree when run from a checkout)
SOURCE_ROOT = Path(__file__).resolve().parents[2]
#: CF version the store and the trajectory datasets follow (flag_values/flag_meanings,
#: units, long_name, _FillValue)
CONVENTIONS = "CF-1.10"


def package_version(name: str) -> str:
    """package_version(name) -> the installed version of a distribution (read from its
    metadata, nothing imported), or "unknown"."""
    try:
        return version(name)
    except PackageNotFoundError:
        return "unknown"


def software_version() -> str:
    """The installed magpend-sweep version, or "unknown" (a source tree not installed)."""
    return package_version("magpend-sweep")


def relative_path(path: str | os.PathLike, cwd: str | os.PathLike | None = None) -> str:
    """relative_path(path, cwd=None) -> ``path`` relative to ``cwd`` (default: the working
    directory) when it lies inside it, else as given."""
    p = Path(path)
    base = Path(cwd) if cwd is not None else Path.cwd()
    try:
        return str(p.resolve().relative_to(base.resolve())) if p.is_absolute() else str(p)
    except ValueError:
        return str(p)


def command_line(argv: Iterable[str], paths: Iterable[str | None] = ()) -> str:
    """command_line(argv, paths=()) -> "sweep ARGV..." as a shell line; each argument equal
    to one of ``paths`` is written relative to the working directory (``relative_path``)."""
    rel = {str(p): relative_path(p) for p in paths if p}
    return shlex.join(["sweep", *(rel.get(a, a) for a in argv)])


@cache
def git_state(root: str = str(SOURCE_ROOT)) -> tuple[str, bool] | None:
    """git_state(root) -> (commit, modified) of the checkout the package runs from, or None
    when it is not a git work tree (an installed wheel) or git is not available."""
    if not (Path(root) / ".git").exists():
        return None
    try:
        head = subprocess.run(
            ["git", "-C", root, "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if head.returncode != 0:
            return None
        status = subprocess.run(
            ["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return head.stdout.strip(), bool(status.stdout.strip())


def software_attrs() -> dict[str, Any]:
    """software_attrs() -> {"software_version", "jax_version", "jaxlib_version"} and, from
    a git checkout, {"git_commit", "git_modified"}."""

    out: dict[str, Any] = {
        "software_version": software_version(),
        "jax_version": package_version("jax"),
        "jaxlib_version": package_version("jaxlib"),
    }
    state = git_state()
    if state is not None:
        out["git_commit"], out["git_modified"] = state[0], int(state[1])
    return out


def attributes(command: str, action: str = "created") -> dict[str, Any]:
    """attributes(command, action="created") -> the provenance attributes of an output:
    ``history`` ("<UTC time> <action> by `<command>`"), ``command_line`` and
    ``software_attrs()``."""
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    return {
        "history": f"{now} {action} by `{command}`",
        "command_line": command,
        **software_attrs(),
    }
