"""The chunk task of a sweep: what a Dask worker runs for one chunk (integrate it, commit its
block). The module imports no JAX (the client references ``compute_chunk``); the task loads
``sweep.engine.batch`` on the worker."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from ..config import Config
from ..store import Grid, Layout, write_chunk
from .lanes import draw_index
from .records import Records, unpack


def nominal_layout(cfg: Config, records: Records) -> Layout:
    """The layout of a nominal sweep: one variable per metric record, then ``done``."""
    return Layout(records.metrics)


def compute_chunk(
    store: str,
    cfg: Config,
    grid: Grid,
    chunk: int,
    records: bytes,
    epoch: str,
    layout: Callable[[Config, Records], Layout] = nominal_layout,
) -> dict[str, Any]:
    """compute_chunk(store, cfg, grid, chunk, records, epoch, layout=nominal_layout) ->
    summary: integrate one chunk and commit its region.

    Runs on a worker. Stages every metric variable of the chunk's block and its ``done``
    block and commits them only if ``epoch`` still owns the store (``sweep.store.fencing``).

    Parameters
    ----------
    store : str
        Absolute path of the store (workers may run in another directory).
    cfg : Config
    grid : Grid
        With the store's chunks.
    chunk : int
        The chunk number.
    records : bytes
        The run's law and metric records (``sweep.engine.records.pack``).
    epoch : str
        The run's epoch token (``sweep.store.fencing``).
    layout : callable
        The product's layout (``layout(cfg, records)``): its variables are what the chunk
        commits.

    Returns
    -------
    dict
        Only numbers and names: chunk, points, trajectories (points x samples), steps
        (trajectory-steps taken), success (successful trajectories), compute_s and write_s
        (s), worker ("host:pid").

    Raises
    ------
    sweep.store.fencing.StoreFenced
        Another run owns the store now; nothing was written.
    """
    from .batch import evaluate_points  # JAX: loaded on the worker, never in the client

    t0 = time.perf_counter()
    recs = unpack(records)
    points = grid.points(chunk)
    metrics = evaluate_points(
        cfg,
        points,
        pad_to=grid.capacity,
        records=recs,
        index=draw_index(grid, chunk),  # what keys the draws: never the chunk
        early_exit=cfg.integrator.early_exit,
    )
    t1 = time.perf_counter()
    write_chunk(store, grid, chunk, metrics, epoch, layout(cfg, recs).metrics)
    t2 = time.perf_counter()
    steps = int(np.rint(np.asarray(metrics["t_stop"], np.float64) / cfg.model_dt).sum())
    return {
        "chunk": chunk,
        "points": len(points["E0"]),
        "trajectories": int(np.size(metrics["success"])),  # points x samples
        "steps": steps,
        "success": int(np.count_nonzero(metrics["success"])),
        "compute_s": t1 - t0,
        "write_s": t2 - t1,
        "worker": f"{socket.gethostname()}:{os.getpid()}",
    }
