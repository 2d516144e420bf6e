"""Writing one chunk of every variable, fenced (``sweep.store.fencing``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

import kernels as K

from .fencing import write_chunk_fenced
from .files import quiet_zarr
from .grid import Grid, check_region
from .layout import DONE


def encode_metrics(
    metrics: dict[str, np.ndarray], shape: tuple[int, ...], records: tuple[K.Metric, ...]
) -> dict[str, np.ndarray]:
    """encode_metrics(metrics, shape, records) -> the chunk's arrays to write.

    Parameters
    ----------
    metrics : dict of str to numpy.ndarray
        One (n,) array per record, C order over the block.
    shape : tuple of int
        The block shape (product n).
    records : tuple of kernels.Metric

    Returns
    -------
    dict of str to numpy.ndarray
        Arrays of ``shape`` (a per-sample record: ``shape`` + (samples,)) in the records'
        dtypes.
    """
    out = {}
    for m in records:
        v = np.asarray(metrics[m.name]).astype(m.dtype)
        out[m.name] = v.reshape((*shape, v.shape[-1]) if getattr(m, "sample", False) else shape)
    return out


def write_chunk(
    path: str | Path,
    grid: Grid,
    chunk: int,
    metrics: dict[str, np.ndarray],
    epoch: str,
    records: tuple[K.Metric, ...] | None = None,
    *,
    extra: Mapping[str, np.ndarray] | None = None,
    done: bool = True,
) -> None:
    """write_chunk(path, grid, chunk, metrics, epoch, records=None, *, extra=None, done=True)
    -> None: the chunk's block of every metric variable and of the ``extra`` variables, then
    its ``done`` block (1), fenced by ``epoch``.

    Staged and committed through ``sweep.store.fencing``: nothing is visible unless ``epoch`` still
    owns the store (StoreFenced otherwise), and then every file is whole and on disk before
    ``done`` says so. Checks first that the block is exactly one zarr chunk of every array (a
    misaligned write could race another task on a shared chunk file). ``records``: the metric
    records (a sweep task's; default kernels.METRICS). ``extra``: blocks of further variables
    (the chunk's shape); ``done=False`` commits without ``done``, the last of ``extra``
    renamed last (a first pass whose chunk a later pass completes).
    """
    records = tuple(K.METRICS.values()) if records is None else records
    shape = grid.chunk_shape(chunk)
    values = encode_metrics(metrics, shape, records)
    values.update({k: np.asarray(v).reshape(shape) for k, v in (extra or {}).items()})
    if done:
        values[DONE] = np.ones(shape, np.uint8)
    last = DONE if done else list(values)[-1]
    with quiet_zarr():
        write_chunk_fenced(
            path, grid.block_index(chunk), grid.region(chunk), values, epoch, last=last,
            check=check_region,
        )  # fmt: skip
