"""What runs on a Dask worker: one chunk task and the worker setup plugin.

Unpickling ``compute_chunk`` on a worker imports this module, hence ``kernels``, which
enables JAX float64 before anything is traced; ``JaxSetup`` does the same explicitly when a
worker joins (local or remote) and checks it.
"""

from __future__ import annotations

import os
import socket
import time
from typing import Any

import numpy as np
from distributed.diagnostics.plugin import WorkerPlugin

import kernels as K  # noqa: F401  (x64 on in every process that runs a task)

from .batch import Problem, evaluate_points
from .config import Config
from .grid import Grid
from .store import write_chunk


def compute_chunk(store: str, cfg: Config, grid: Grid, chunk: int) -> dict[str, Any]:
    """compute_chunk(store, cfg, grid, chunk) -> summary: integrate one chunk, write its region.

    Runs on a worker. Writes every data variable of the chunk's block, then its ``done`` block.
    Returns only numbers: points, trajectory steps, successes, seconds.
    """
    t0 = time.perf_counter()
    points = grid.points(chunk)
    metrics = evaluate_points(
        cfg, points, pad_to=grid.capacity, early_exit=cfg.integrator.early_exit
    )
    t1 = time.perf_counter()
    write_chunk(store, grid, chunk, metrics)
    t2 = time.perf_counter()
    dt = Problem.from_config(cfg).dt
    steps = int(np.rint(np.asarray(metrics["t_stop"], np.float64) / dt).sum())
    return {
        "chunk": chunk,
        "points": len(points["E0"]),
        "steps": steps,
        "success": int(np.count_nonzero(metrics["success"])),
        "compute_s": t1 - t0,
        "write_s": t2 - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }


class JaxSetup(WorkerPlugin):
    """Worker plugin: import ``kernels`` (which enables JAX float64) before any task runs,
    on local and remote workers alike, and check that it took effect."""

    name = "magpend-sweep-jax-setup"
    idempotent = True

    def setup(self, worker=None):
        import jax

        import kernels  # noqa: F401

        if not jax.config.jax_enable_x64:
            raise RuntimeError("JAX float64 is off on this worker after importing kernels")
