"""The first run into a new store, repeated in fresh processes.

The template of a new store used to be written in a background thread while the main thread
imported dask for the cluster; two threads importing dask.utils at once made Python hand one
of them a partially initialized module (``ImportError: cannot import name 'import_required'
from partially initialized module 'dask.utils'``), in about 1 run in 4 (1 in 2 on a loaded
2-core machine). Only a fresh process imports dask for the first time, and only a new store
writes a template, so the test repeats exactly that: 20 first runs in fresh interpreters. A
1-in-4 failure passes all 20 with probability 0.75^20 = 0.3 %.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np

from sweep.store import read_done
from tests._cli import REPO, sweep_command

RUNS = 20
PARALLEL = 2  # two at a time: the race is inside one client process; a busy machine widens it

CONFIG = """\
[integrator]
dt = 1e-3
t_end = 0.05

[grid]
E0 = [10.0, 20.0]
P0 = 0.0
Delta0 = [0.0, 1.0]

[run]
workers = 1
"""


def test_first_run_into_a_new_store_never_fails(tmp_path):
    (tmp_path / "tiny.toml").write_text(CONFIG)
    path = os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "PYTHONPATH": path}
    results: list[tuple[int, str]] = []
    for start in range(0, RUNS, PARALLEL):
        procs = [
            subprocess.Popen(
                [*sweep_command(), "run", "tiny.toml", "-o", f"s{k}.zarr", "-q"],
                cwd=tmp_path,
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
                text=True,
            )
            for k in range(start, start + PARALLEL)
        ]
        for p in procs:
            out, _ = p.communicate(timeout=180)
            results.append((p.returncode, out))
    failures = [out for rc, out in results if rc != 0]
    assert not failures, f"{len(failures)} of {RUNS} first runs failed; first:\n{failures[0]}"
    for k in range(RUNS):
        done = read_done(Path(tmp_path) / f"s{k}.zarr")
        assert done.shape == (2, 1, 2, 1, 1) and np.all(done == 1)
