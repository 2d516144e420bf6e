"""Planning a run before anything is created: the arguments, the size, what is at the store
path, and the layout a new or an existing store takes."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from ..config import (
    LEGACY_CORE_DIMS,
    MAX_WORKERS,
    SCHEDULER_ADDRESS,
    Config,
    ConfigError,
    config_from_dict,
    is_range_table,
    result_settings,
    samples_of,
)
from ..store import LOCK_NAME, Grid, Layout, variables
from .records import Records


def default_store(config_path: str | Path) -> Path:
    """outputs/<config stem>.zarr (SPEC section 5)."""
    return Path("outputs") / f"{Path(config_path).stem}.zarr"


def check_scheduler(address: str | None) -> str | None:
    """A Dask scheduler address (tcp://host:port, host:port, tls://...), or ConfigError."""
    if address is None:
        return None
    a = address.strip()
    if a.lower().startswith(("http://", "https://")):
        raise ConfigError(
            f"--scheduler = {address!r}: an http address is the dashboard, not the scheduler; "
            "give the scheduler's address, e.g. tcp://127.0.0.1:8786"
        )
    if not SCHEDULER_ADDRESS.fullmatch(a):
        raise ConfigError(
            f"--scheduler = {address!r}: not a scheduler address; expected e.g. "
            "tcp://127.0.0.1:8786"
        )
    return a


def check_workers(workers: int, local: bool) -> None:
    """--workers / run.workers: 1..512, and for a local cluster at most 2 per usable core."""
    if not 1 <= workers <= MAX_WORKERS:
        raise ConfigError(f"--workers = {workers}: must be in 1..{MAX_WORKERS}")
    if local:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        most = 2 * (cores or 1)
        if workers > most:
            raise ConfigError(
                f"--workers = {workers}: a local cluster takes at most 2 worker processes per "
                f"usable core ({most} here); use --scheduler or [cluster] for more"
            )


def check_store_location(store: Path) -> None:
    """Refuse a store path below a file (it could never be created) and a symbolic link to
    nothing (a dangling link)."""
    if store.is_symlink() and not store.exists():
        raise ConfigError(
            f"-o {str(store)!r}: a symbolic link to {os.readlink(store)!r}, which does not "
            "exist; create that folder, remove the link or choose another store path"
        )
    for parent in store.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(
                    f"-o {str(store)!r}: {str(parent)!r} is a file, not a folder; choose a "
                    "store path inside a folder"
                )
            return


#: trajectory-steps per second and core assumed by the --yes estimate: a planning figure,
#: below the measured rates of benchmarks/RESULTS.md so that the estimate errs long
PLANNING_STEPS_PER_CORE_S = 2.5e7


def bytes_per_point(records: Records | None = None, layout: Layout | None = None) -> int:
    """Uncompressed bytes one grid point takes in the store (every variable)."""
    if layout is not None:
        return layout.bytes_per_point
    metrics = None if records is None else records.metrics
    return sum(np.dtype(dt).itemsize for dt, _ in variables(metrics).values())


def check_size(
    cfg: Config,
    grid: Grid,
    yes: bool,
    records: Records | None = None,
    layout: Layout | None = None,
) -> None:
    """Hard limit on the store size; --yes for a grid or an estimate beyond the soft limits
    (the estimate takes the finest step the run integrates: the full model's, where it runs)."""
    lim = cfg.limits
    gb = grid.size * bytes_per_point(records, layout) / 1e9
    if gb > lim.max_store_gb:
        raise ConfigError(
            f"grid = {grid.size:,} points: the store would take {gb:.3g} GB uncompressed, more "
            f"than limits.max_store_gb = {lim.max_store_gb}; make the grid coarser or raise "
            "the limit"
        )
    steps = cfg.integrator.t_end / getattr(cfg.integrator, cfg.finest_dt_key)
    # every sampled rig of an uncertain sweep, and every sampled initial state, is a
    # trajectory of its own
    states = cfg.sampling.n if cfg.sampling is not None else 1
    core_hours = grid.size * samples_of(cfg) * states * steps / PLANNING_STEPS_PER_CORE_S / 3600
    big = []
    if grid.size > lim.confirm_points:
        big.append(f"{grid.size:,} points (limits.confirm_points = {lim.confirm_points:,})")
    if core_hours > lim.confirm_core_hours:
        big.append(
            f"up to {core_hours:.3g} core-hours (limits.confirm_core_hours = "
            f"{lim.confirm_core_hours})"
        )
    if big and not yes:
        raise ConfigError(
            f"grid = {' x '.join(str(n) for n in grid.shape)}: this sweep is large ("
            + "; ".join(big)
            + "); pass --yes to run it"
        )


def check_grid_given(cfg: Config) -> None:
    """`sweep run` needs a [grid] with at least one entry (else it would be one point)."""
    if not cfg.grid.entries():
        raise ConfigError(
            "grid = {} (no [grid] entries): a sweep needs at least one grid dimension, e.g. "
            "grid.E0 = [10.0, 20.0] (`sweep simulate` runs a single trajectory)"
        )


def check_store_path(info, overwrite: bool, fingerprint: str, cfg: Config | None = None) -> None:
    """Refuse what must not be touched: a foreign path, or another config's store."""
    path = str(info.path)
    if info.kind == "foreign":
        ours = info.path.is_dir() and (info.path / LOCK_NAME).exists()
        if not (overwrite and ours):
            what = "a file" if info.path.is_file() else "not a sweep store"
            raise ConfigError(
                f"store {path!r} exists and is {what} (no zarr.json with config_sha256); "
                "refusing to write there; choose another path with -o"
            )
    if info.kind == "sweep" and not overwrite:
        old = str(info.attrs.get("config_sha256"))
        if old != fingerprint:
            diff = config_diff(info.attrs.get("config", ""), cfg) if cfg is not None else ""
            raise ConfigError(
                f"store {path!r} holds config_sha256 {old[:16]}..., this config is "
                f"{fingerprint[:16]}...{diff}; use --overwrite to replace it or -o for "
                "another store"
            )


def layout_workers(cfg: Config, workers: int, local: bool, client=None) -> int:
    """The number of workers a new store's chunks are laid out for (``Grid.from_config``
    splits a grid into at least that many chunks): the local cluster's ``workers``; a batch
    [cluster]'s cores x jobs; the workers of ``client``; else ``workers`` (--workers or
    run.workers: with --scheduler, give the cluster's number of workers)."""
    if client is not None:
        return max(1, len(client.nthreads()))
    if not local and cfg.cluster.kind in ("slurm", "pbs"):
        return cfg.cluster.cores * cfg.cluster.jobs
    return workers


def legacy_grid(info, cfg: Config, grid: Grid) -> Grid:
    """The grid of a store of this sweep written by an earlier version, whose dimensions were
    always E0, P0, Delta0, i0, eta and then the other entries (``LEGACY_CORE_DIMS``): that
    grid, where the store has those dimensions and this config's values along them; else
    ``grid``. Such a store keeps resuming (its config_sha256 is this config's)."""
    if info.kind != "sweep" or info.dims == grid.dims:
        return grid
    if info.attrs.get("config_sha256") != cfg.fingerprint():
        return grid
    try:
        coords = cfg.grid_coords(core=LEGACY_CORE_DIMS)
        old = Grid(coords, info.chunks) if tuple(coords) == info.dims else None
    except (ConfigError, ValueError):
        return grid
    return old if old is not None and old.shape == info.shape else grid


def store_layout(info, cfg: Config, grid: Grid) -> tuple[Config, Grid, str]:
    """The store's own layout when it holds this sweep in other chunks (a config that differs
    only in run.chunk_points, a store laid out for another number of workers, or a store of a
    version that chunked differently) or along the dimensions of an earlier version
    (``legacy_grid``): returns the config with the store's chunk_points, the store's grid and
    a note (none when only the number of workers differs: the layout follows the workers by
    design); else (cfg, grid, "")."""
    grid = legacy_grid(info, cfg, grid)
    if info.kind != "sweep" or (info.chunks == grid.chunks and info.shape == grid.shape):
        return cfg, grid, ""
    try:
        stored = config_from_dict(tomllib.loads(info.attrs.get("config", "")))
    except (ConfigError, tomllib.TOMLDecodeError):
        return cfg, grid, ""
    mine, theirs = (result_settings(c.model_dump(mode="json")) for c in (cfg, stored))
    for d in (mine, theirs):
        d["run"].pop("chunk_points", None)
    if mine != theirs or info.dims != grid.dims or info.shape != grid.shape:
        return cfg, grid, ""
    adopted = cfg.model_copy(
        update={"run": cfg.run.model_copy(update={"chunk_points": stored.run.chunk_points})}
    )
    if adopted.fingerprint() != info.attrs.get("config_sha256"):
        return cfg, grid, ""
    try:
        store_grid = Grid(grid.coords, info.chunks)
    except ValueError:
        return cfg, grid, ""
    if stored.run.chunk_points == cfg.run.chunk_points:
        return adopted, store_grid, ""  # laid out for another number of workers
    note = (
        f"the store is laid out in chunks {info.chunks} (run.chunk_points = "
        f"{stored.run.chunk_points}), this config asks for run.chunk_points = "
        f"{cfg.run.chunk_points} ({grid.chunks}): resuming with the store's own layout "
        "(results do not depend on chunking; --overwrite rebuilds it)"
    )
    return adopted, store_grid, note


def _flatten(data: dict, prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and not is_range_table(v):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def config_diff(stored_toml: str, cfg: Config, limit: int = 3) -> str:
    """' (differs in a.b: old -> new, ...)' between a store's config text and cfg, or ''."""
    try:
        old = config_from_dict(tomllib.loads(stored_toml)).model_dump(mode="json")
    except Exception:
        return ""
    new = cfg.model_dump(mode="json")
    a, b = _flatten(result_settings(old)), _flatten(result_settings(new))
    keys = [k for k in sorted(a.keys() | b.keys()) if a.get(k) != b.get(k)]
    if not keys:
        return ""
    parts = [f"{k}: {a.get(k)!r} -> {b.get(k)!r}" for k in keys[:limit]]
    more = f" and {len(keys) - limit} more" if len(keys) > limit else ""
    return f" (differs in {', '.join(parts)}{more})"
