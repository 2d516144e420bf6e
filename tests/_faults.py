"""Fault injection for the reliability tests: a Dask worker preload (never imported by the
package). The faults are chosen by the JSON in $MAGPEND_TEST_FAULTS, for example

    {"marks": DIR, "kill": [5], "oserror_once": [7],
     "hold": {"t_end": 3.0, "chunk": 0, "release": FILE}}

- kill: a task of these chunks ends its worker process at once (os._exit), every attempt;
- oserror_once: the first attempt of these chunks (across all workers) raises OSError;
- hold: the task of this chunk of a config with this t_end computes, then waits before it
  commits until the file ``release`` exists; what its commit then did is written to
  ``DIR/hold-result`` ("committed" or the exception's class name);
- delay_s: every task waits this long before it commits (a slow chunk that costs no CPU;
  the chunk tasks of `sweep run`, of a sampled sweep, of the multi-fidelity averaged pass and of
  `sweep compare`);
- batch_delay_s: every dense batch (``sweep.engine.points.evaluate_batch``: the multi-fidelity
  full pass, certify, refine) waits this long before it computes;
- batch_oserror_once: the first batch (across all workers) raises OSError;
- full_after: after this many commits every commit fails with ENOSPC (a disk that fills).

Each fault leaves a marker file in DIR, so a test counts what it injected.
"""

from __future__ import annotations

import errno
import json
import os
import threading
import time
from pathlib import Path

_task = threading.local()  # the config of the task running in this thread


def dask_setup(worker) -> None:
    spec = json.loads(os.environ.get("MAGPEND_TEST_FAULTS", "{}"))
    if not spec:
        return
    import sweep.engine.points as pointwork
    import sweep.engine.tasks as tasks
    import sweep.studies.sampling as sampling
    import sweep.trust.compare as compare
    import sweep.trust.multifidelity as multifidelity

    marks = Path(spec["marks"])
    compute, write = tasks.compute_chunk, tasks.write_chunk
    evaluate_batch = pointwork.evaluate_batch

    def faulty_compute(store, cfg, grid, chunk, records, epoch, **kw):
        if chunk in spec.get("kill", []):
            (marks / f"kill-{chunk}-{os.getpid()}").touch()
            os._exit(3)
        if chunk in spec.get("oserror_once", []):
            try:
                os.close(os.open(marks / f"oserror-{chunk}", os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                raise OSError(errno.EIO, "injected transient I/O error")
        return compute(store, cfg, grid, chunk, records, epoch, **kw)

    def holding_write(store, grid, chunk, metrics, epoch, records=None, **kw):
        hold = spec.get("hold")
        if hold and chunk == hold["chunk"] and getattr(_task, "t_end", None) == hold["t_end"]:
            (marks / "hold-waiting").touch()
            deadline = time.monotonic() + 300
            while not Path(hold["release"]).exists() and time.monotonic() < deadline:
                time.sleep(0.05)
            try:
                write(store, grid, chunk, metrics, epoch, records, **kw)
            except Exception as err:
                (marks / "hold-result").write_text(type(err).__name__)
                raise
            (marks / "hold-result").write_text("committed")
            return
        time.sleep(spec.get("delay_s", 0.0))
        full_after = spec.get("full_after")
        if full_after is not None and len(list(marks.glob("commit-*"))) >= full_after:
            (marks / f"enospc-{chunk}-{time.monotonic_ns()}").touch()
            raise OSError(errno.ENOSPC, "No space left on device (injected)")
        write(store, grid, chunk, metrics, epoch, records, **kw)
        if full_after is not None:
            (marks / f"commit-{chunk}").touch()

    def compute_with_t_end(store, cfg, grid, chunk, records, epoch, **kw):
        _task.t_end = cfg.integrator.t_end
        return faulty_compute(store, cfg, grid, chunk, records, epoch, **kw)

    def slow_batch(*args, **kw):
        if spec.get("batch_oserror_once"):
            try:
                os.close(os.open(marks / "batch-oserror", os.O_CREAT | os.O_EXCL))
            except FileExistsError:
                pass
            else:
                raise OSError(errno.EIO, "injected transient I/O error in a batch")
        time.sleep(spec.get("batch_delay_s", 0.0))
        return evaluate_batch(*args, **kw)

    tasks.compute_chunk = compute_with_t_end
    tasks.write_chunk = holding_write
    # the other chunk tasks write through sweep.store.write_chunk too
    multifidelity.write_chunk = holding_write
    compare.write_chunk = holding_write
    sampling.write_chunk = holding_write
    pointwork.evaluate_batch = slow_batch
