"""Dask futures of one run, each retried with backoff: chunks and batches alike."""

from __future__ import annotations

import sys
import time
from collections.abc import Iterator
from typing import Any, TextIO

from ..store import StoreFenced
from .jobwatch import POLL_S, watch_of


def log(msg: str, stream: TextIO | None = None) -> None:
    print(msg, file=stream or sys.stdout, flush=True)


#: a run stops submitting when this many attempts in a row failed (at least; twice the
#: workers if more): every chunk failing alike (a full disk, a read-only store) is no reason
#: to compute all of them three times before saying so
STOP_AFTER_FAILURES = 6


class Tasks:
    """Tasks(client, run, submit, *, label, name): Dask futures of one run, each retried.

    ``submit(job, attempt)`` submits one attempt of a job (a chunk, a batch of points) and
    returns its future; ``add(job)`` submits its first attempt, also while ``results()`` runs.
    ``results()`` yields (job, result) as jobs finish. A job that fails (an exception, a
    worker it killed) is submitted again after ``run.retry_backoff * 2^k`` seconds
    (client-side: no worker is held while waiting), at most ``run.retries`` times, while the
    others go on; then it is given up (``failed``: job -> cause). When ``STOP_AFTER_FAILURES``
    attempts in a row fail (twice the workers, if more), every job left is given up
    (``stopped``: the cause). ``StoreFenced`` is raised at once. ``label`` starts the log lines
    ("sweep run"), ``name(job)`` names a job in them ("chunk 5"). The batch jobs of a
    watched client (``sweep.engine.jobwatch``) are polled while it waits, and every finished
    job counts as progress.
    """

    def __init__(self, client, run, submit, *, label: str = "sweep run", name=None):
        from distributed import as_completed

        self.client = client
        self.submit_fn = submit
        self.label = label
        self.name = name or (lambda job: f"chunk {job}")
        self.retries, self.backoff = run.retries, run.retry_backoff
        self.stop_after = max(STOP_AFTER_FAILURES, 2 * len(client.nthreads()))
        self.meta: dict[Any, tuple[Any, int]] = {}
        self.waiting: list[tuple[float, int, Any, int]] = []  # (due, order, job, attempt)
        self.pending = as_completed()
        self.watch = watch_of(client)
        self.failed: dict[Any, str] = {}
        self.retried = 0
        self.stopped = ""
        self._order = 0

    @property
    def in_flight(self) -> int:
        """Jobs submitted or waiting for a retry."""
        return len(self.meta) + len(self.waiting)

    def add(self, job, attempt: int = 0) -> None:
        fut = self.submit_fn(job, attempt)
        self.meta[fut] = (job, attempt)
        self.pending.add(fut)

    def _next_done(self):
        """The next finished future, or None when a retry is due first."""
        while True:
            if self.waiting and self.waiting[0][0] <= time.monotonic():
                return None
            if not self.waiting and self.watch is None:
                return next(iter(self.pending))  # blocks; StopIteration: nothing left
            if self.pending.has_ready():
                return next(iter(self.pending))  # ready: does not block
            if self.watch is not None:
                self.watch.poll()  # WorkersLost: no worker will come
                if not self.pending.count():
                    return next(iter(self.pending))  # StopIteration: nothing left
            due = self.waiting[0][0] - time.monotonic() if self.waiting else 0.05
            time.sleep(min(0.05, max(0.0, due)))

    def results(self) -> Iterator[tuple[Any, Any]]:
        import heapq

        in_a_row = 0
        try:
            while self.meta or self.waiting:
                fut = self._next_done() if self.meta else None
                if fut is None:
                    if not self.meta:  # only retries left: wait for the first one
                        time.sleep(max(0.0, self.waiting[0][0] - time.monotonic()))
                    _, _, job, attempt = heapq.heappop(self.waiting)
                    self.add(job, attempt)
                    continue
                job, attempt = self.meta.pop(fut)
                try:
                    result = self._result(fut)
                except StoreFenced:
                    raise
                except Exception as err:
                    cause = failure_cause(err)
                    fut.release()
                    in_a_row += 1
                    if in_a_row >= self.stop_after:
                        self.failed[job] = cause
                        self._stop_all(cause, in_a_row)
                        break
                    if attempt < self.retries:
                        self.retried += 1
                        delay = self.backoff * 2**attempt
                        log(
                            f"{self.label}: {self.name(job)} failed ({cause}); retry "
                            f"{attempt + 1} of {self.retries} in {delay:g} s"
                        )
                        self._order += 1
                        item = (time.monotonic() + delay, self._order, job, attempt + 1)
                        heapq.heappush(self.waiting, item)
                    else:
                        self.failed[job] = cause
                        log(f"{self.label}: {self.name(job)} failed {attempt + 1} times ({cause})")
                    continue
                in_a_row = 0
                fut.release()
                if self.watch is not None:
                    self.watch.progressed()
                yield job, result
        except BaseException:
            self.cancel()
            raise

    def _result(self, fut):
        """The result of a finished future. Watched, it is fetched in steps of POLL_S with
        the jobs polled between: a result held only by a worker whose job has just ended is
        computed again, which needs a job that the watch submits."""
        if self.watch is None:
            return fut.result()
        while True:
            try:
                return fut.result(timeout=POLL_S)
            except TimeoutError:
                if fut.status in ("error", "cancelled"):
                    raise  # the task's own TimeoutError
                self.watch.poll()

    def cancel(self) -> None:
        """Cancel every job still running or waiting (an interrupt, an error)."""
        self.client.cancel(list(self.meta), force=True)
        self.meta.clear()
        self.waiting.clear()

    def _stop_all(self, cause: str, n: int) -> None:
        """Give up on every job not finished: they fail with the cause that stopped the run."""
        log(f"{self.label}: the last {n} attempts all failed ({cause}); stopping")
        self.stopped = cause
        self.client.cancel(list(self.meta), force=True)
        for job, _ in self.meta.values():
            self.failed.setdefault(job, f"not attempted again after {n} failures in a row")
        for _, _, job, _ in self.waiting:
            self.failed.setdefault(job, cause)
        self.meta.clear()
        self.waiting.clear()


def failure_cause(err: BaseException) -> str:
    """One line naming a chunk's failure (KilledWorker: the worker died running it)."""
    name = type(err).__name__
    if name == "KilledWorker":
        return "KilledWorker: its worker process died while running it"
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{name}: {text[:200]}" if text else name
