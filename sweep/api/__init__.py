"""sweep.api: the Python API: ``run`` (a sweep that returns its Dataset, in memory or from a
store it creates or resumes), ``simulate`` (one trajectory), ``open`` (a store), and the
``ds.magpend`` accessor (the config, `sweep plot`'s maps, success rates with Wilson
intervals, the share done, free vs controlled), registered when this package is imported.

``sweep`` loads it on first use of one of its names (``import sweep`` stays light).
May import: sweep.views, sweep.trust, sweep.studies, sweep.engine, sweep.store, sweep.config,
kernels.
"""

from .opening import MagpendAccessor, open
from .running import IN_PROCESS_POINTS, run
from .simulating import simulate

__all__ = ["IN_PROCESS_POINTS", "MagpendAccessor", "open", "run", "simulate"]
