"""sweep.trust: how far a map can be trusted.

Owns `sweep compare` (both models on one grid; the product "compare"), the multi-fidelity
sweep (the averaged model screens, the full model decides where the screen is not trusted;
the product "multifidelity"), `sweep certify` and `sweep refine` (annotations of a finished
store: recomputed points, a finer boundary), basin entropy, and the label maps they share
(``basins``: neighbours, boundary cells, periodic Delta0). May import: sweep.engine,
sweep.store, sweep.config, kernels.
"""

from . import annotations, compare, multifidelity

__all__ = ["annotations", "compare", "multifidelity"]
