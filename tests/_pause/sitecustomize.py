"""Fault injection for the kill tests: a `sweep` process paused at a chosen change to a
store's files, for the test to SIGKILL it there. Python imports this file at start-up (as
``sitecustomize``) when its folder leads PYTHONPATH (``tests._cli.pause_env``); the package
never imports it. Chosen by the JSON in $MAGPEND_TEST_PAUSE, for example

    {"store": PATH, "log": FILE, "marks": DIR, "after": 7}
    {"store": PATH, "log": FILE, "marks": DIR, "path": "zarr.json", "before": true}

- a *change* is a rename or replace, a removal (a file, an empty folder; a tree removes its
  files and folders one by one) or a new folder, at a path inside ``store``; each one that
  succeeds is appended to ``log`` as "N OP PATH" (PATH relative to the store);
- ``after``: once the N-th change is made, the thread that made it writes the change to
  ``DIR/paused`` and sleeps;
- ``path`` (relative to the store): the same at the first change of that path (a replace or
  rename: its target), before it is made when ``before`` is true.

Only the process that imports it first counts: the Dask workers it starts inherit the
variable and are left alone.
"""

from __future__ import annotations

import json
import os
import threading
import time

_SPEC = json.loads(os.environ.get("MAGPEND_TEST_PAUSE") or "{}")
_OWNER = "MAGPEND_TEST_PAUSE_PID"


def _install(spec: dict) -> None:
    store = os.path.abspath(spec["store"])
    lock = threading.Lock()
    state = {"n": 0}

    def where(path, dir_fd=None) -> str | None:
        path = os.fsdecode(os.fspath(path))
        if dir_fd is not None and not os.path.isabs(path):
            path = os.path.join(os.readlink(f"/proc/self/fd/{dir_fd}"), path)
        path = os.path.abspath(path)
        if path == store or path.startswith(store + os.sep):
            return os.path.relpath(path, store)
        return None

    def pause(what: str) -> None:
        with open(os.path.join(spec["marks"], "paused"), "w") as f:
            f.write(what)
        while True:
            time.sleep(60)

    def wrap(name: str, op, two: bool):
        def changed(*args, **kw):
            if two:
                rel = where(args[1], kw.get("dst_dir_fd")) or where(args[0], kw.get("src_dir_fd"))
            else:
                rel = where(args[0], kw.get("dir_fd"))
            if rel is None:
                return op(*args, **kw)
            at = rel == spec.get("path") and not state.get("done")  # the chosen path, once
            if at and spec.get("before"):
                state["done"] = True
                pause(f"before {name} {rel}")
            out = op(*args, **kw)
            with lock:
                state["n"] += 1
                n = state["n"]
                with open(spec["log"], "a") as f:
                    f.write(f"{n} {name} {rel}\n")
                hit = spec.get("after") == n
                if at and not spec.get("before"):
                    state["done"] = hit = True
            if hit:
                pause(f"after {n} {name} {rel}")
            return out

        return changed

    for name, two in (("replace", True), ("rename", True), ("unlink", False),
                      ("remove", False), ("rmdir", False), ("mkdir", False)):  # fmt: skip
        setattr(os, name, wrap(name, getattr(os, name), two))


if _SPEC and os.environ.get(_OWNER) in (None, str(os.getpid())):
    os.environ[_OWNER] = str(os.getpid())
    _install(_SPEC)
