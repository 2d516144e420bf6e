"""The environment of a `sweep` process paused at a chosen change to a store's files
(``sitecustomize`` in this folder: what a change is, how the point is chosen)."""

from __future__ import annotations

import json
import os
from pathlib import Path

from tests._cli import env

HERE = Path(__file__).resolve().parent


def pause_env(store: Path, log: Path, marks: Path | None = None, **at) -> dict[str, str]:
    """``tests._cli.env()`` for a `sweep` process that logs every change to ``store``'s files
    into ``log`` and, given ``at`` (``after=N``, or ``path=REL`` with ``before=True``), writes
    ``marks/paused`` there and sleeps."""
    spec = {"store": str(store), "log": str(log), "marks": str(marks or log.parent), **at}
    e = env(MAGPEND_TEST_PAUSE=json.dumps(spec))
    e["PYTHONPATH"] = os.pathsep.join([str(HERE), e["PYTHONPATH"]])
    e.pop("MAGPEND_TEST_PAUSE_PID", None)
    return e


def changes(log: Path) -> list[tuple[int, str, str]]:
    """The changes a process logged: (N, operation, path relative to the store)."""
    out = []
    for line in log.read_text().splitlines():
        n, op, path = line.split(" ", 2)
        out.append((int(n), op, path))
    return out
