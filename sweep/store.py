"""The sweep store (SPEC section 6): a zarr v3 group that ``xarray.open_zarr`` reads.

Layout: one array per coordinate (float64, ``units``/``long_name``), one per metric record
(kernels.METRICS: SPEC section 3 and any registered one) and a ``done`` uint8 mask, all with
the grid's dimensions and the chunk shape of ``sweep.grid.Grid`` (one chunk = one task). The
template (metadata, coordinates, consolidated metadata) is written once by ``create_store``;
afterwards only chunk files are written, each by the one task that owns its block
(``write_chunk``), data first and its ``done`` block last, so a crash can never mark unwritten
data as done and the metadata never changes again.

``StoreLock`` is an OS-level lock (``fcntl.flock``) on ``<store>/.sweep.lock``: one writer at
a time, released by the kernel when its process ends in any way (a SIGKILL included).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import shutil
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ._shared import CONVENTIONS, software_version
from .config import Config, ConfigError, dim_attrs
from .grid import Grid, check_region

LOCK_NAME = ".sweep.lock"
#: the variable that marks computed points (not a metric)
DONE = "done"
_DONE_ATTRS = {
    "units": "1",
    "long_name": "point computed",
    "flag_values": [0, 1],
    "flag_meanings": "not_computed computed",
}


#: variables a multi-fidelity store holds besides the metrics: (dtype, CF attributes, fill
#: value declared as _FillValue: 255 reads as missing, "not computed yet")
MULTIFIDELITY_VARIABLES: dict[str, tuple[str, dict[str, Any], int]] = {
    "success_averaged": (
        "uint8",
        {
            "units": "1",
            "long_name": "success of the averaged model (the multi-fidelity sweep's first pass)",
            "flag_values": [0, 1],
            "flag_meanings": "false true",
        },
        255,
    ),
    "decided_by": (
        "uint8",
        {
            "units": "1",
            "long_name": "decided by the full model (1) or the averaged one (0), whose verdict "
            "and metrics the point holds (missing: undecided)",
            "flag_values": [0, 1],
            "flag_meanings": "averaged full",
        },
        255,
    ),
}
#: variables and groups the trust tools add to a finished store (``sweep certify``,
#: ``sweep refine``): not part of a run's layout, kept when a run resumes
ANNOTATIONS = ("certified", "t_reach_shift", "refine")


def extra_variables(cfg: Config) -> dict[str, tuple[str, dict[str, Any], int]]:
    """extra_variables(cfg) -> the variables a store of ``cfg`` holds besides the metrics and
    ``done``: {name: (dtype, CF attributes, declared fill value)} (multi-fidelity only)."""
    return dict(MULTIFIDELITY_VARIABLES) if cfg.model.kind == "multifidelity" else {}


def store_variables(cfg: Config, metrics: tuple[str, ...]) -> tuple[str, ...]:
    """store_variables(cfg, metrics) -> the names of every data variable a run of ``cfg``
    writes: the metrics, the extra variables, ``done``."""
    return (*metrics, *extra_variables(cfg), DONE)


def variables(metrics: tuple[K.Metric, ...] | None = None) -> dict[str, tuple[str, dict]]:
    """variables(metrics=None) -> the store's data variables in store order.

    Parameters
    ----------
    metrics : tuple of kernels.Metric, optional
        Default: every registered metric (kernels.METRICS).

    Returns
    -------
    dict of str to (str, dict)
        {name: (dtype, CF attributes)}: one per metric record, then ``done``.
    """
    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    out = {m.name: (m.dtype, m.attrs) for m in metrics}
    out[DONE] = ("uint8", dict(_DONE_ATTRS))
    return out


def _compressor():
    from zarr.codecs import BloscCodec

    return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")


@contextmanager
def _quiet_zarr():
    """zarr warns that consolidated metadata is not in the v3 spec (xarray reads it fine) and,
    when it lists the group, that the lock file is not a zarr node (it is not meant to be)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        warnings.filterwarnings("ignore", message=f"Object at {LOCK_NAME} is not recognized")
        yield


# -- template ---------------------------------------------------------------------------------


def global_attrs(
    cfg: Config, name: str = "", metrics: tuple[K.Metric, ...] | None = None
) -> dict[str, Any]:
    """global_attrs(cfg, name="", metrics=None) -> the store's global attributes: those of
    SPEC section 6, CF title/source/history/Conventions, and ``metrics`` (the metric
    variables in record order). ``name`` (the config file's) goes into the history."""
    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    model = cfg.model.kind
    form = "full (6)-(7)" if model == "full" else f"averaged ({cfg.model.form})"
    steps: dict[str, Any] = {"dt": cfg.model_dt}  # the step the model actually takes (s)
    if model == "multifidelity":
        form = f"multifidelity: averaged ({cfg.model.form}) where trusted, full (6)-(7) elsewhere"
        steps = {"dt": cfg.integrator.dt, "averaged_dt": cfg.integrator.averaged_dt}
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    version = software_version()
    extra = list(extra_variables(cfg))
    return {
        "title": f"Basin map of magnetic energy localization ({cfg.control.law}, {model} model)",
        "source": f"magpend-sweep {version}: JAX fixed-step RK4 with streamed metrics",
        "history": f"{now} created by `sweep run {name}`".replace("  ", " "),
        "Conventions": CONVENTIONS,
        "config": cfg.to_toml(),
        "config_sha256": cfg.fingerprint(),
        "software_version": version,
        "model": model,
        "model_form": form,
        "magnets": cfg.model.magnets,
        "control_law": cfg.control.law,
        "target": cfg.control.target,
        "integrator": "RK4",
        **steps,
        "t_end": cfg.integrator.t_end,
        "precision": cfg.integrator.precision,
        "early_exit": int(cfg.integrator.early_exit),
        "dims": list(cfg.grid_coords()),
        "metrics": [m.name for m in metrics],
        **({"extra_variables": extra} if extra else {}),
    }


def template(cfg: Config, grid: Grid, name: str = "", metrics: tuple[K.Metric, ...] | None = None):
    """template(cfg, grid, name="", metrics=None) -> lazy xarray.Dataset of the store.

    Coordinates with their CF attributes (``config.dim_attrs``), one variable per metric
    record (default kernels.METRICS) and ``done``, all filled lazily (nothing computed).

    Raises
    ------
    ConfigError
        A metric is named like a grid dimension or ``done``.
    """
    import dask.array as da
    import xarray as xr

    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    attrs = dim_attrs()
    clash = [m.name for m in metrics if m.name in grid.coords or m.name == DONE]
    if clash:
        raise ConfigError(f"metric names {clash} are taken by grid dimensions or {DONE!r}")
    coords = {
        d: (d, v, {"units": attrs[d][0], "long_name": attrs[d][1]}) for d, v in grid.coords.items()
    }
    # what a not-computed chunk reads as: the declared fill value, else 0
    fills = {m.name: m.fill_value if m.declare_fill else 0 for m in metrics} | {DONE: 0}
    specs = {v: (dt, at) for v, (dt, at) in variables(metrics).items() if v != DONE}
    for v, (dt, at, fill) in extra_variables(cfg).items():
        specs[v], fills[v] = (dt, at), fill
    specs[DONE] = variables(())[DONE]
    data = {
        v: (grid.dims, da.full(grid.shape, fills[v], dtype=dt, chunks=grid.chunks), dict(at))
        for v, (dt, at) in specs.items()
    }
    return xr.Dataset(data, coords=coords, attrs=global_attrs(cfg, name, metrics))


def create_store(
    path: str | Path,
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
) -> None:
    """create_store(path, cfg, grid, name="", metrics=None) -> None: write the template.

    The directory may exist holding only the lock file (see ``clear_store``). A metric record
    with ``declare_fill`` gets its fill value as _FillValue and as the zarr fill value (xarray
    then reads it, and every chunk not written yet, as missing); the other integer variables
    declare none (0 is a value there: false, ok, not computed; ``done`` tells which points
    are computed).
    """
    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    ds = template(cfg, grid, name, metrics)
    fill = {m.name: m.fill_value if m.declare_fill else None for m in metrics} | {DONE: None}
    fill |= {v: f for v, (_, _, f) in extra_variables(cfg).items()}
    encoding: dict[str, dict[str, Any]] = {}
    for v in ds.data_vars:
        enc: dict[str, Any] = {"chunks": grid.chunks, "compressors": (_compressor(),)}
        enc["_FillValue"] = fill[v]
        if fill[v] is not None:  # a chunk not written yet reads as missing too
            enc["fill_value"] = fill[v]
        encoding[v] = enc
    with _quiet_zarr():
        ds.to_zarr(
            str(path), mode="a", compute=False, encoding=encoding, zarr_format=3, consolidated=True
        )


def clear_store(path: str | Path) -> None:
    """clear_store(path) -> None: remove everything in the store directory except the lock
    file (which a running ``StoreLock`` holds: deleting it would let a second writer in)."""
    path = Path(path)
    for entry in path.iterdir():
        if entry.name == LOCK_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def remove_partials(path: str | Path) -> int:
    """remove_partials(path) -> the number of ``*.partial`` temporary files deleted (zarr's
    atomic writes leave them when killed)."""
    n = 0
    for p in Path(path).rglob("*.partial"):
        p.unlink(missing_ok=True)
        n += 1
    return n


# -- inspection -------------------------------------------------------------------------------


@dataclass(frozen=True)
class StoreInfo:
    """What is at a store path.

    Parameters
    ----------
    path : Path
    kind : {"absent", "empty", "sweep", "foreign"}
    attrs : dict
        The root attributes (of a sweep store: config, config_sha256, ...).
    shape, chunks, dims : tuple
        Of the ``done`` array (a sweep store).
    variables : tuple of str
        The data variables (metrics and done).
    """

    path: Path
    kind: str
    attrs: dict[str, Any]
    shape: tuple[int, ...] = ()
    chunks: tuple[int, ...] = ()
    dims: tuple[str, ...] = ()
    variables: tuple[str, ...] = ()  #: data variables (metrics and done), in store order


def inspect_store(path: str | Path) -> StoreInfo:
    """inspect_store(path) -> StoreInfo, reading only the root metadata (zarr.json, with the
    consolidated metadata of its members); never raises for what it finds there."""
    path = Path(path)
    if not path.exists():
        return StoreInfo(path, "absent", {})
    if not path.is_dir():
        return StoreInfo(path, "foreign", {})
    names = {p.name for p in path.iterdir()} - {LOCK_NAME}
    if not names:
        return StoreInfo(path, "empty", {})
    meta_file = path / "zarr.json"
    try:
        meta = json.loads(meta_file.read_text())
    except (OSError, ValueError):
        return StoreInfo(path, "foreign", {})
    attrs = meta.get("attributes", {}) if isinstance(meta, dict) else {}
    if "config_sha256" not in attrs:
        return StoreInfo(path, "foreign", attrs)
    members = (meta.get("consolidated_metadata") or {}).get("metadata", {})
    done = members.get("done", {})
    shape = tuple(done.get("shape", ()))
    chunks = tuple(done.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape", ()))
    dims = tuple(done.get("dimension_names", ()))
    names = tuple(
        k for k in members if k not in dims and "/" not in k and k not in ANNOTATIONS
    )  # the trust tools' annotations (ANNOTATIONS) are no part of the run's layout
    return StoreInfo(path, "sweep", attrs, shape, chunks, dims, names)


def check_layout(info: StoreInfo, grid: Grid, metrics: tuple[str, ...] | None = None) -> None:
    """check_layout(info, grid, metrics=None) -> None if the store fits this run.

    Raises
    ------
    ConfigError
        The store's shape, chunks or dimensions are not the grid's, or (given ``metrics``, the
        run's metric names) its variables are not those metrics and ``done``.
    """
    if (info.shape, info.chunks, info.dims) != (grid.shape, grid.chunks, grid.dims):
        raise ConfigError(
            f"store {str(info.path)!r} has dims {info.dims}, shape {info.shape}, chunks "
            f"{info.chunks}; this config needs {grid.dims}, {grid.shape}, {grid.chunks}; "
            "use --overwrite to rebuild it or -o for another store"
        )
    if metrics is not None and set(info.variables) != {*metrics, DONE}:
        raise ConfigError(
            f"store {str(info.path)!r} holds the variables {', '.join(sorted(info.variables))}; "
            f"this run computes {', '.join(metrics)} (and {DONE}); use --overwrite to rebuild it "
            "or -o for another store"
        )


def open_group(path: str | Path, mode: str = "r"):
    """open_group(path, mode="r") -> the store's zarr v3 group (zarr's warnings about
    consolidated metadata and the lock file silenced)."""
    import zarr

    with _quiet_zarr():
        return zarr.open_group(str(path), mode=mode, zarr_format=3)


def read_done(path: str | Path) -> np.ndarray:
    """read_done(path) -> the ``done`` mask (uint8, grid shape); 1 byte per point."""
    return np.asarray(open_group(path)[DONE][...])


def chunks_done(done: np.ndarray, grid: Grid) -> np.ndarray:
    """chunks_done(done, grid) -> bool per chunk: every point of its block is done."""
    return np.array([bool(np.all(done[r] == 1)) for _, r in grid.iter_regions()], dtype=bool)


# -- writing a chunk --------------------------------------------------------------------------


def encode_metrics(
    metrics: dict[str, np.ndarray], shape: tuple[int, ...], records: tuple[K.Metric, ...]
) -> dict[str, np.ndarray]:
    """encode_metrics(metrics, shape, records) -> the chunk's arrays to write.

    Parameters
    ----------
    metrics : dict of str to numpy.ndarray
        One (n,) array per record, C order over the block.
    shape : tuple of int
        The block shape (product n).
    records : tuple of kernels.Metric

    Returns
    -------
    dict of str to numpy.ndarray
        Arrays of ``shape`` in the records' dtypes.
    """
    return {m.name: np.asarray(metrics[m.name]).astype(m.dtype).reshape(shape) for m in records}


def write_chunk(
    path: str | Path,
    grid: Grid,
    chunk: int,
    metrics: dict[str, np.ndarray],
    records: tuple[K.Metric, ...] | None = None,
    group=None,
) -> None:
    """write_chunk(path, grid, chunk, metrics, records=None) -> None: the chunk's block of
    every metric variable, then its ``done`` block (1).

    Checks first that the block is exactly one zarr chunk of every array (a misaligned write
    could race another task on a shared chunk file). ``records``: the metric records (a
    sweep task's; default kernels.METRICS).
    """
    records = tuple(K.METRICS.values()) if records is None else records
    region = grid.region(chunk)
    g = group if group is not None else open_group(path, mode="r+")
    arrays = {name: g[name] for name in (*(m.name for m in records), DONE)}
    for name, arr in arrays.items():
        check_region(region, tuple(arr.chunks), tuple(arr.shape), name)
    values = encode_metrics(metrics, grid.chunk_shape(chunk), records)
    for m in records:
        arrays[m.name][region] = values[m.name]
    arrays[DONE][region] = np.ones(grid.chunk_shape(chunk), np.uint8)


# -- the lock ---------------------------------------------------------------------------------


class StoreBusy(ConfigError):
    """Another process holds the store's lock."""


class StoreLock:
    """StoreLock(path): exclusive ``fcntl.flock`` on ``<path>/.sweep.lock`` (non-blocking).

    ``acquire()`` raises StoreBusy when another process holds it. The lock belongs to the
    open file description, so the kernel drops it when the process dies (no stale lock).
    The file is never written (its content and mtime stay as they are), only locked.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path) / LOCK_NAME
        self._fd: int | None = None

    def acquire(self) -> StoreLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise StoreBusy(
                    f"store {str(self.path.parent)!r} is in use by another `sweep run`; "
                    "wait for it to finish or use another store (-o)"
                ) from None
            raise
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> StoreLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
