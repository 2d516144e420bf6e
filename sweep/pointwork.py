"""Dense batches of arbitrary points on Dask workers: what the trust tools compute.

A chunk task integrates one block of the grid; the trust tools need other sets of points
(the untrusted points of a multi-fidelity sweep, wherever they lie; a random fraction to
certify; the new points of a refinement level, off the grid). ``Batcher`` packs such points
into dense batches, one task each, and the client gets their metrics back (small: a few
hundred kB per batch). A batch is padded to a fixed width with *dead lanes* (E0 = NaN:
status 1 from the start, never active), so every batch of a run compiles one shape and the
padding costs only the first segment of the integrator, not a trajectory per padded lane;
the real lanes' results do not depend on the padding (the kernels never look across lanes).

The module imports no JAX: the task loads ``sweep.batch`` on the worker.
"""

from __future__ import annotations

import itertools
import math
import time
import uuid
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from .config import Config
from .records import Records, pack, unpack

#: narrowest padded batch: small batches are padded to the next power of two at or above it
MIN_PAD = 64


def pad_width(n: int, batch: int) -> int:
    """pad_width(n, batch) -> the width a batch of n points is padded to: ``batch`` for a
    full batch, else the next power of two >= n (at least MIN_PAD, at most ``batch``)."""
    if n >= batch:
        return n
    return min(batch, max(MIN_PAD, 1 << max(0, math.ceil(math.log2(max(n, 1))))))


def evaluate_batch(
    cfg: Config, points: dict[str, np.ndarray], width: int, records: bytes
) -> dict[str, np.ndarray]:
    """evaluate_batch(cfg, points, width, records) -> metrics of the points (worker side).

    Parameters
    ----------
    cfg : Config
        The model, law and integrator to use.
    points : dict of str to numpy.ndarray
        (n,) arrays of every grid dimension.
    width : int
        Lanes to integrate (>= n); lanes n..width-1 are dead (E0 = NaN).
    records : bytes
        ``sweep.records.pack`` of the law and metric records.

    Returns
    -------
    dict of str to numpy.ndarray
        One (n,) array per metric record.
    """
    from .batch import evaluate_points  # JAX: on the worker only

    n = len(points["E0"])
    pts = {}
    for k, v in points.items():
        v = np.asarray(v, np.float64)
        pad = np.full(width - n, np.nan if k == "E0" else v[-1])
        pts[k] = np.concatenate([v, pad])
    out = evaluate_points(cfg, pts, records=unpack(records))
    return {k: np.asarray(v)[:n] for k, v in out.items()}


@dataclass
class Batch:
    """One submitted batch: the caller's ``index`` (an array naming its points), the future."""

    index: np.ndarray
    future: Any
    submitted: float


class Batcher:
    """Batcher(client, cfg, records, batch): submit points in dense batches of at most
    ``batch`` points (one task each) and collect their metrics.

    ``submit(points, index)`` splits ``points`` ((n,) arrays) into batches of nearly equal
    size, at least one per worker when there are enough points; ``results()`` yields
    (index, metrics) per finished batch in completion order; a failed batch raises.
    """

    def __init__(self, client, cfg: Config, records: Records, batch: int):
        self.client = client
        self.cfg = cfg
        self.blob = pack(records)
        self.batch = max(1, int(batch))
        self.workers = max(1, len(client.nthreads()))
        self._key = f"batch-{cfg.fingerprint()[:8]}-{uuid.uuid4().hex[:8]}"
        self._n = 0
        from distributed import as_completed

        self._pending: dict[Any, Batch] = {}
        self._ac = as_completed()

    @property
    def in_flight(self) -> int:
        return len(self._pending)

    def submit(self, points: dict[str, np.ndarray], index: np.ndarray) -> int:
        """Submit the points (index: one entry per point, returned with its results);
        returns the number of batches."""
        n = len(index)
        if n == 0:
            return 0
        # at least one batch per worker when there are enough points, and a whole number of
        # batches per worker, so that no worker is left alone with the last one
        n_batches = math.ceil(n / self.batch)
        if n_batches > 1:
            n_batches = math.ceil(n_batches / self.workers) * self.workers
        n_batches = max(n_batches, min(self.workers, math.ceil(n / MIN_PAD)))
        bounds = np.linspace(0, n, n_batches + 1).round().astype(int)
        for a, b in itertools.pairwise(bounds):
            part = {k: np.asarray(v)[a:b] for k, v in points.items()}
            width = pad_width(b - a, self.batch)
            fut = self.client.submit(
                evaluate_batch, self.cfg, part, width, self.blob, key=f"{self._key}-{self._n}",
                pure=False,
            )  # fmt: skip
            self._n += 1
            self._pending[fut.key] = Batch(np.asarray(index)[a:b], fut, time.perf_counter())
            self._ac.add(fut)
        return n_batches

    def results(self) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray]]]:
        """Yield (index, metrics) of each batch as it finishes, until none is in flight
        (batches submitted meanwhile are followed too)."""
        while self._pending:
            fut = next(self._ac)
            b = self._pending.pop(fut.key)
            try:
                out = fut.result()
            except Exception as err:
                for other in self._pending.values():
                    other.future.cancel()
                self._pending.clear()
                raise RuntimeError(f"a batch task failed: {type(err).__name__}: {err}") from err
            fut.release()
            yield b.index, out


@contextmanager
def worker_client(workers: int = 2, scheduler: str | None = None, client=None) -> Iterator[Any]:
    """worker_client(workers=2, scheduler=None, client=None) -> a Dask client with the
    sweep's worker setup (float64, compile cache; local workers pinned to a core each), as
    `sweep run` starts it: a LocalCluster of ``workers`` processes, or the scheduler at
    ``scheduler``; or ``client`` itself (set up, not closed)."""
    from .engine import _client, _setup_workers, check_scheduler

    scheduler = check_scheduler(scheduler)
    with ExitStack() as stack:
        if client is None:
            client = _client(scheduler, workers, stack)
            _setup_workers(client, pin=scheduler is None)
        else:
            _setup_workers(client, pin=False)
        yield client


def evaluate_on_workers(
    client, cfg: Config, points: dict[str, np.ndarray], batch: int, records: Records | None = None
) -> dict[str, np.ndarray]:
    """evaluate_on_workers(client, cfg, points, batch, records=None) -> the metrics of every
    point, (n,) arrays in the order of ``points``, computed in dense batches on the
    client's workers."""
    records = records or Records.from_config(cfg)
    n = len(points["E0"])
    out: dict[str, np.ndarray] = {}
    b = Batcher(client, cfg, records, batch)
    b.submit(points, np.arange(n))
    for idx, metrics in b.results():
        for k, v in metrics.items():
            if k not in out:
                out[k] = np.empty(n, dtype=np.asarray(v).dtype)
            out[k][idx] = v
    return out
