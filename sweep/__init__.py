"""sweep: config, grid, chunking, Dask orchestration, zarr storage, CLI and figures.

The packages, by layer (each imports only those below it; docs/ARCHITECTURE.md):
``commands`` / ``api`` -> ``views`` / ``trust`` / ``studies`` -> ``engine`` -> ``store`` ->
``config`` -> ``kernels``. Importing ``sweep`` imports the layers whose products register
with the engine (``studies``, ``trust``); none of them imports JAX. The Python API (``run``,
``simulate``, ``open``, the ``ds.magpend`` accessor: ``sweep.api``) loads on first use.
"""

from . import studies, trust  # noqa: F401 (their products register with sweep.engine.products)
from .config import Config, ConfigError, load_config

__all__ = [
    "Config",
    "ConfigError",
    "Problem",
    "evaluate_points",
    "load_config",
    "open",
    "run",
    "simulate",
]

_API = ("open", "run", "simulate")


def __getattr__(name: str):
    # batch imports JAX, the API xarray and distributed: loaded on first use, so that the CLI
    # client stays free of them
    if name in ("Problem", "evaluate_points"):
        from .engine import batch

        return getattr(batch, name)
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'sweep' has no attribute {name!r}")
