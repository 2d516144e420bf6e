"""Dense batches of arbitrary points on Dask workers: what the trust tools compute.

A chunk task integrates one block of the grid; the trust tools need other sets of points
(the untrusted points of a multi-fidelity sweep, wherever they lie; a random fraction to
certify; the new points of a refinement level, off the grid). ``Batcher`` packs such points
into dense batches, one task each, and the client gets their metrics back (small: a few
hundred kB per batch). A batch is padded to a fixed width with *dead lanes* (E0 = NaN:
status 1 from the start, never active), so every batch of a run compiles one shape and the
padding costs only the first segment of the integrator, not a trajectory per padded lane;
the real lanes' results do not depend on the padding (the kernels never look across lanes).

The module imports no JAX: the task loads ``sweep.engine.batch`` on the worker.
"""

from __future__ import annotations

import itertools
import math
import uuid
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from typing import Any

import numpy as np

from ..config import Config
from .records import Records, pack, unpack

#: narrowest padded batch: small batches are padded to the next power of two at or above it
MIN_PAD = 64
#: the key of a points dict that carries each point's draw index (``lanes.draw_index``: what
#: keys its [realism] noise), not a dimension
DRAW_INDEX = "_draw_index"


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
        ``sweep.engine.records.pack`` of the law and metric records.

    Returns
    -------
    dict of str to numpy.ndarray
        One (n,) array per metric record.
    """
    from .batch import evaluate_points  # JAX: on the worker only

    n = len(points["E0"])
    points = dict(points)
    index = points.pop(DRAW_INDEX, None)
    if index is not None:
        index = np.concatenate([index, np.repeat(index[-1:], width - n)]).astype(np.uint32)
    pts = {}
    for k, v in points.items():
        v = np.asarray(v, np.float64)
        pad = np.full(width - n, np.nan if k == "E0" else v[-1])
        pts[k] = np.concatenate([v, pad])
    out = evaluate_points(cfg, pts, records=unpack(records), index=index)
    return {k: np.asarray(v)[:n] for k, v in out.items()}


class Batcher:
    """Batcher(client, cfg, records, batch, label="batches"): submit points in dense batches
    of at most ``batch`` points (one task each) and collect their metrics.

    ``submit(points, index)`` splits ``points`` ((n,) arrays) into batches of nearly equal
    size, at least one per worker when there are enough points; ``results()`` yields
    (index, metrics) per finished batch in completion order, also of batches submitted
    meanwhile. A failing batch is retried as a failing chunk is (``jobs.Tasks``:
    run.retries, run.retry_backoff); one that keeps failing ends up in ``failed`` (batch ->
    cause; ``failed_points``: batch -> its number of points), the others go on.
    """

    def __init__(
        self,
        client,
        cfg: Config,
        records: Records,
        batch: int,
        label: str = "batches",
        *,
        whole: bool = False,
    ):
        from .jobs import Tasks

        #: every batch padded to ``batch`` lanes: one compiled shape (the chunks' own, where
        #: batch is their capacity); dead lanes at the end fill whole blocks, which the
        #: early-exit loop leaves at once
        self.whole = whole
        self.client = client
        self.cfg = cfg
        self.blob = pack(records)
        self.batch = max(1, int(batch))
        self.workers = max(1, len(client.nthreads()))
        self._key = f"batch-{cfg.fingerprint()[:8]}-{uuid.uuid4().hex[:8]}"
        self._n = 0
        self._jobs: dict[int, tuple[dict[str, np.ndarray], int, np.ndarray]] = {}
        self.tasks = Tasks(
            client, cfg.run, self._submit, label=label,
            name=lambda b: f"batch {b} ({len(self._jobs[b][2])} points)",
        )  # fmt: skip
        self.failed_points: dict[int, int] = {}

    @property
    def in_flight(self) -> int:
        return self.tasks.in_flight

    @property
    def failed(self) -> dict[int, str]:
        return self.tasks.failed

    def _submit(self, job: int, attempt: int):
        part, width, _ = self._jobs[job]
        return self.client.submit(
            evaluate_batch, self.cfg, part, width, self.blob, key=f"{self._key}-{job}-{attempt}",
            pure=False,
        )  # fmt: skip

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
            width = max(self.batch, b - a) if self.whole else pad_width(b - a, self.batch)
            self._jobs[self._n] = (part, width, np.asarray(index)[a:b])
            self.tasks.add(self._n)
            self._n += 1
        return n_batches

    def results(self) -> Iterator[tuple[np.ndarray, dict[str, np.ndarray]]]:
        """Yield (index, metrics) of each batch as it finishes, until none is in flight
        (batches submitted meanwhile are followed too); failed batches are not yielded."""
        try:
            for job, out in self.tasks.results():
                yield self._jobs.pop(job)[2], out
        except BaseException:
            self.tasks.cancel()
            raise
        finally:
            for job in self.tasks.failed:
                if job in self._jobs:
                    self.failed_points[job] = len(self._jobs.pop(job)[2])

    def cancel(self) -> None:
        self.tasks.cancel()


@contextmanager
def worker_client(
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    cfg: Config | None = None,
) -> Iterator[Any]:
    """worker_client(workers=None, scheduler=None, client=None, cfg=None) -> a Dask client
    with the sweep's worker setup (float64, compile cache; local workers pinned to a core
    each), as `sweep run` starts it: the scheduler at ``scheduler`` (default
    cfg's cluster.address of kind "scheduler"), the batch cluster of cfg's [cluster], or a
    LocalCluster of ``workers`` processes (default cfg's run.workers; checked as `sweep run`
    checks them); or ``client`` itself (set up, not closed).

    Ctrl-C, SIGTERM and SIGHUP in the block close the workers quietly and raise
    ``Interrupted`` with the line "interrupted; nothing written" (the trust tools write once
    their points are computed; the CLI prints it after the command's name).
    """
    from .interrupts import Interrupted, ignoring_signals, signal_number
    from .plan import check_scheduler, check_workers
    from .worker_plugin import setup_workers
    from .workers import make_client, quiet_logs

    if scheduler is None and cfg is not None and cfg.cluster.kind == "scheduler":
        scheduler = cfg.cluster.address
    scheduler = check_scheduler(scheduler)
    local = client is None and scheduler is None and (cfg is None or cfg.cluster.kind == "local")
    if workers is None:
        workers = cfg.run.workers if cfg is not None else 2
    check_workers(workers, local)
    with ExitStack() as stack:
        try:
            if client is None:
                client = make_client(scheduler, workers, stack, cfg)
            setup_workers(client, pin=local)
            yield client
        except KeyboardInterrupt as err:
            with ignoring_signals():
                quiet_logs()
                stack.close()
            raise Interrupted(signal_number(err), "interrupted; nothing written") from None


def evaluate_on_workers(
    client,
    cfg: Config,
    points: dict[str, np.ndarray],
    batch: int,
    records: Records | None = None,
    index: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """evaluate_on_workers(client, cfg, points, batch, records=None, index=None) -> the
    metrics of every point, (n,) arrays in the order of ``points``, computed in dense batches
    on the client's workers (retried as chunks are); ``index``: each point's draw index in
    its store (what keys its [realism] noise; default 0..n-1).

    Raises
    ------
    RuntimeError
        Batches kept failing after their retries.
    """
    records = records or Records.from_config(cfg)
    n = len(points["E0"])
    if index is not None:
        points = {**points, DRAW_INDEX: np.asarray(index, np.uint32)}
    out: dict[str, np.ndarray] = {}
    b = Batcher(client, cfg, records, batch)
    b.submit(points, np.arange(n))
    for idx, metrics in b.results():
        for k, v in metrics.items():
            if k not in out:
                out[k] = np.empty(n, dtype=np.asarray(v).dtype)
            out[k][idx] = v
    if b.failed:
        causes = "; ".join(f"batch {j}: {why}" for j, why in sorted(b.failed.items())[:3])
        raise RuntimeError(
            f"{len(b.failed)} batches ({sum(b.failed_points.values()):,} points) failed "
            f"{cfg.run.retries + 1} times ({causes}); nothing written"
        )
    return out
