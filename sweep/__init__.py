"""sweep: config, grid, chunking, Dask orchestration, zarr storage, CLI and figures."""

from .config import Config, ConfigError, load_config

__all__ = ["Config", "ConfigError", "Problem", "evaluate_points", "load_config"]


def __getattr__(name: str):
    # batch imports JAX: loaded on first use, so that the CLI client stays free of it
    if name in ("Problem", "evaluate_points"):
        from . import batch

        return getattr(batch, name)
    raise AttributeError(f"module 'sweep' has no attribute {name!r}")
