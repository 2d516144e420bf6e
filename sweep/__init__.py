"""sweep: config, grid, chunking, Dask orchestration, zarr storage, CLI and figures."""

from .batch import Problem, evaluate_points
from .config import Config, ConfigError, load_config

__all__ = ["Config", "ConfigError", "Problem", "evaluate_points", "load_config"]
