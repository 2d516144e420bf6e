"""sweep.studies: robustness studies, as products of the engine.

Owns the uncertain sweep (``uncertainty``: every grid point integrated for sampled rigs; its
store holds the per-point success probability with its 95 % Wilson interval and the other
aggregates, and optionally every metric per sample), registered as the product "uncertain";
basin stability by sampling (``sampling``: the initial states of [sampling] integrated at every
grid point; the share that localizes with its Wilson interval and standard error), the product
"sampled" (with [uncertainty]: one interval over both); and the minimal fatal shock (``shock``,
the search in ``shock_search``), the product "shock" (`sweep shock`). What each lane of such a
batch integrates (the draws of the rigs, the sensor and actuator inputs of [realism]) is the
batch bridge's (``sweep.engine.lanes``); the sections and their checks are the config's
(``sweep.config.studies``). May import: sweep.engine, sweep.store, sweep.config, kernels.
"""

from . import sampling, shock, shock_search, uncertainty

__all__ = ["sampling", "shock", "shock_search", "uncertainty"]
