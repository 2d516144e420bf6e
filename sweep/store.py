"""The sweep store (SPEC section 6): a zarr v3 group that ``xarray.open_zarr`` reads.

Layout: one array per coordinate (float64, ``units``/``long_name``), one per metric of SPEC
section 3 and a ``done`` uint8 mask, all with the grid's dimensions and the chunk shape of
``sweep.grid.Grid`` (one chunk = one task). The template (metadata, coordinates, consolidated
metadata) is written once by ``create_store``; afterwards only chunk files are written, each
by the one task that owns its block (``write_chunk``), data first and its ``done`` block last,
so a crash can never mark unwritten data as done and the metadata never changes again.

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

from .config import DIM_ATTRS, Config, ConfigError
from .grid import Grid, check_region

LOCK_NAME = ".sweep.lock"
CONVENTIONS = "CF-1.10"

_BOOL = {"flag_values": [0, 1], "flag_meanings": "false true"}

#: (dtype, attributes) of every data variable, in store order
VARIABLES: dict[str, tuple[str, dict[str, Any]]] = {
    "t_reach": (
        "float64",
        {"units": "s", "long_name": "first time the target share s reaches s_reach (NaN: never)"},
    ),
    "held": (
        "uint8",
        {"units": "1", "long_name": "localization held from t_reach to t_stop", **_BOOL},
    ),
    "success": (
        "uint8",
        {"units": "1", "long_name": "energy localized on the target (reached and held)", **_BOOL},
    ),
    "E_reach": (
        "float64",
        {"units": "1", "long_name": "E(t_reach)/E(0), share of the excitation left at t_reach"},
    ),
    "P_min": ("float64", {"units": "1", "long_name": "minimum of P(t) up to t_stop"}),
    "P_max": ("float64", {"units": "1", "long_name": "maximum of P(t) up to t_stop"}),
    "P_end": ("float64", {"units": "1", "long_name": "P(t_stop), energy distribution (13)"}),
    "E_end": (
        "float64",
        {"units": "rad2 s-2", "long_name": "E(t_stop), trace of the energy matrix (9)"},
    ),
    "i_peak": ("float64", {"units": "A", "long_name": "largest absolute coil current"}),
    "coil_energy": (
        "float64",
        {"units": "J", "long_name": "coil Joule heat, integral of R (i1^2 + i2^2) dt"},
    ),
    "t_stop": (
        "float64",
        {
            "units": "s",
            "long_name": "time of the last step taken: t_end, E < e_floor E(0), hold lost, "
            "or a status stop",
        },
    ),
    "status": (
        "uint8",
        {
            "units": "1",
            "long_name": "trajectory status",
            "flag_values": [int(s) for s in K.STATUS_MEANINGS],
            "flag_meanings": " ".join(K.STATUS_MEANINGS[s] for s in K.STATUS_MEANINGS),
        },
    ),
    "done": (
        "uint8",
        {
            "units": "1",
            "long_name": "point computed",
            "flag_values": [0, 1],
            "flag_meanings": "not_computed computed",
        },
    ),
}
assert tuple(VARIABLES)[:-1] == K.METRIC_NAMES, "store variables must follow kernels.METRIC_NAMES"
DATA_VARS = K.METRIC_NAMES


def software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("magpend-sweep")
    except PackageNotFoundError:
        return "unknown"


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


def global_attrs(cfg: Config, name: str = "") -> dict[str, Any]:
    """The global attributes of SPEC section 6 plus CF title/source/history/Conventions."""
    model = cfg.model.kind
    form = "full (6)-(7)" if model == "full" else f"averaged ({cfg.model.averaged_form})"
    now = _dt.datetime.now(_dt.UTC).replace(microsecond=0).isoformat()
    version = software_version()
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
        "dt": cfg.model_dt,  # the step the model actually takes (s)
        "t_end": cfg.integrator.t_end,
        "precision": cfg.integrator.precision,
        "early_exit": int(cfg.integrator.early_exit),
        "dims": list(cfg.grid_coords()),
    }


def template(cfg: Config, grid: Grid, name: str = ""):
    """template(cfg, grid) -> lazy xarray.Dataset of the store (no data computed)."""
    import dask.array as da
    import xarray as xr

    coords = {
        d: (d, v, {"units": DIM_ATTRS[d][0], "long_name": DIM_ATTRS[d][1]})
        for d, v in grid.coords.items()
    }
    fill = {"float64": np.nan, "uint8": 0}
    data = {
        v: (
            grid.dims,
            da.full(grid.shape, fill[dt], dtype=dt, chunks=grid.chunks),
            dict(attrs),
        )
        for v, (dt, attrs) in VARIABLES.items()
    }
    return xr.Dataset(data, coords=coords, attrs=global_attrs(cfg, name))


def create_store(path: str | Path, cfg: Config, grid: Grid, name: str = "") -> None:
    """create_store(path, cfg, grid) -> None: write the template (metadata and coordinates).

    The directory may exist holding only the lock file (see ``clear_store``).
    """
    ds = template(cfg, grid, name)
    encoding: dict[str, dict[str, Any]] = {}
    for v, (dt, _) in VARIABLES.items():
        enc: dict[str, Any] = {"chunks": grid.chunks, "compressors": (_compressor(),)}
        if dt == "uint8":
            enc["_FillValue"] = None  # 0 is a value here (false / ok / not computed), not missing
        encoding[v] = enc
    with _quiet_zarr():
        ds.to_zarr(
            str(path), mode="a", compute=False, encoding=encoding, zarr_format=3, consolidated=True
        )


def clear_store(path: str | Path) -> None:
    """Remove everything in the store directory except the lock file (which a running
    ``StoreLock`` holds: deleting it would let a second writer in)."""
    path = Path(path)
    for entry in path.iterdir():
        if entry.name == LOCK_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


def remove_partials(path: str | Path) -> int:
    """Delete ``*.partial`` temporary files that zarr's atomic writes leave when killed."""
    n = 0
    for p in Path(path).rglob("*.partial"):
        p.unlink(missing_ok=True)
        n += 1
    return n


# -- inspection -------------------------------------------------------------------------------


@dataclass(frozen=True)
class StoreInfo:
    """What is at a store path: ``kind`` is absent, empty, sweep or foreign."""

    path: Path
    kind: str
    attrs: dict[str, Any]
    shape: tuple[int, ...] = ()
    chunks: tuple[int, ...] = ()
    dims: tuple[str, ...] = ()


def inspect_store(path: str | Path) -> StoreInfo:
    """inspect_store(path) -> StoreInfo, reading only the root metadata (zarr.json)."""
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
    return StoreInfo(path, "sweep", attrs, shape, chunks, dims)


def check_layout(info: StoreInfo, grid: Grid) -> None:
    """Raise ConfigError unless the store's shape, chunks and dimensions are the grid's."""
    if (info.shape, info.chunks, info.dims) != (grid.shape, grid.chunks, grid.dims):
        raise ConfigError(
            f"store {str(info.path)!r} has dims {info.dims}, shape {info.shape}, chunks "
            f"{info.chunks}; this config needs {grid.dims}, {grid.shape}, {grid.chunks}; "
            "use --overwrite to rebuild it or -o for another store"
        )


def open_group(path: str | Path, mode: str = "r"):
    import zarr

    with _quiet_zarr():
        return zarr.open_group(str(path), mode=mode, zarr_format=3)


def read_done(path: str | Path) -> np.ndarray:
    """read_done(path) -> the ``done`` mask (uint8, grid shape); 1 byte per point."""
    return np.asarray(open_group(path)["done"][...])


def chunks_done(done: np.ndarray, grid: Grid) -> np.ndarray:
    """chunks_done(done, grid) -> bool per chunk: every point of its block is done."""
    return np.array([bool(np.all(done[r] == 1)) for _, r in grid.iter_regions()], dtype=bool)


# -- writing a chunk --------------------------------------------------------------------------


def encode_metrics(metrics: dict[str, np.ndarray], shape: tuple[int, ...]) -> dict[str, Any]:
    """Metrics of one chunk (1-D, C order) -> arrays of the block shape in store dtypes."""
    out = {}
    for name in DATA_VARS:
        dt = VARIABLES[name][0]
        out[name] = np.asarray(metrics[name]).astype(dt).reshape(shape)
    return out


def write_chunk(
    path: str | Path, grid: Grid, chunk: int, metrics: dict[str, np.ndarray], group=None
) -> None:
    """write_chunk(path, grid, chunk, metrics) -> None: the chunk's block of every variable,
    then its ``done`` block (1). Checks first that the block is exactly one zarr chunk of
    every array (a misaligned write could race another task on a shared chunk file)."""
    region = grid.region(chunk)
    g = group if group is not None else open_group(path, mode="r+")
    arrays = {name: g[name] for name in VARIABLES}
    for name, arr in arrays.items():
        check_region(region, tuple(arr.chunks), tuple(arr.shape), name)
    values = encode_metrics(metrics, grid.chunk_shape(chunk))
    for name in DATA_VARS:
        arrays[name][region] = values[name]
    arrays["done"][region] = np.ones(grid.chunk_shape(chunk), np.uint8)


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
