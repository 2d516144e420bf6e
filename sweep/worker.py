"""Dask worker preload: `dask worker ADDRESS --nthreads 1 --preload sweep.worker`.

The documented module name of the preload; what it does is ``sweep.engine.workers.dask_setup``
(core pinning of one-thread workers, JAX set up before its first import, the signals of the
workers of a local cluster).
"""

from .engine.workers import dask_setup

__all__ = ["dask_setup"]
