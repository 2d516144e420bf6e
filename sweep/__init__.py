"""sweep: config, grid, chunking, Dask orchestration, zarr storage, CLI and figures.

The packages, by layer (each imports only those below it; docs/ARCHITECTURE.md):
``commands`` -> ``views`` / ``trust`` / ``studies`` -> ``run`` -> ``store`` -> ``config`` ->
``kernels``. Importing ``sweep`` imports the layers whose products register with the engine
(``studies``, ``trust``); none of them imports JAX.
"""

from . import studies, trust  # noqa: F401 (their products register with sweep.engine.products)
from .config import Config, ConfigError, load_config

__all__ = ["Config", "ConfigError", "Problem", "evaluate_points", "load_config"]


def __getattr__(name: str):
    # batch imports JAX: loaded on first use, so that the CLI client stays free of it
    if name in ("Problem", "evaluate_points"):
        from .engine import batch

        return getattr(batch, name)
    raise AttributeError(f"module 'sweep' has no attribute {name!r}")
