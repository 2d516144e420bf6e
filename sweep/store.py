"""The sweep store (SPEC section 6): a zarr v3 group that ``xarray.open_zarr`` reads.

Layout: one array per coordinate (float64, ``units``/``long_name``), one per metric record
(kernels.METRICS: SPEC section 3 and any registered one) and a ``done`` uint8 mask, all with
the grid's dimensions and the chunk shape of ``sweep.grid.Grid`` (one chunk = one task). Every
chunk is Blosc-compressed and ends with a CRC32C checksum, so a truncated or altered chunk
file fails to decode instead of reading as other numbers; chunk files lie flat in their
variable's folder (``t_stop/c.0.1.2.0.0``).

The template (metadata, coordinates, consolidated metadata) is written once, atomically: into
a temporary sibling folder, fsynced, then renamed into place (or, into an existing empty store
folder, moved in with the root ``zarr.json`` last), so a failed creation leaves no store, or one
the next run recognizes as unfinished and starts again. Afterwards only chunk files change,
each written by the one task that owns its block through ``sweep.fencing`` (staged, committed
under the commit lock only if the run still owns the store, data first and ``done`` last,
fsynced), so a crash can never mark unwritten data as done and the metadata never changes.

``StoreLock`` is an OS-level lock (``fcntl.flock``) on ``<store>/.sweep.lock``: one writer at
a time, released by the kernel when its process ends in any way (a SIGKILL included).
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
import time
import uuid
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ._shared import CONVENTIONS, software_version
from .config import Config, ConfigError, dim_attrs
from .fencing import (
    EPOCH_NAME,
    STAGING_NAME,
    fsync_dir,
    fsync_tree,
    write_chunk_fenced,
    write_epoch_file,
)
from .grid import Grid, check_region

LOCK_NAME = ".sweep.lock"
#: the engine's own files in a store folder (not zarr nodes; kept when a store is cleared)
HIDDEN = (LOCK_NAME, EPOCH_NAME, STAGING_NAME)
#: chunk files flat in their variable's folder (c.0.1.2...): committing a chunk then creates
#: no directory (each would need its own fsync) and a store is a few folders of files
FLAT_KEYS = {"name": "default", "separator": "."}
#: prefix of the temporary sibling a new template is written into
TEMP_INFIX = ".sweep-new-"
#: the variable that marks computed points (not a metric)
DONE = "done"
_DONE_ATTRS = {
    "units": "1",
    "long_name": "point computed",
    "flag_values": [0, 1],
    "flag_meanings": "not_computed computed",
}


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


def _compressors() -> tuple:
    """Blosc zstd, then a CRC32C of the compressed bytes (checked on every read)."""
    from zarr.codecs import BloscCodec, Crc32cCodec

    return (BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), Crc32cCodec())


@contextmanager
def _quiet_zarr():
    """zarr warns that consolidated metadata is not in the v3 spec (xarray reads it fine) and,
    when it lists the group, that the engine's files are not zarr nodes (they are not meant
    to be)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Consolidated metadata is currently not part")
        warnings.filterwarnings("ignore", message=r"Object at \.sweep[.\w-]* is not recognized")
        yield


# -- template ---------------------------------------------------------------------------------


def global_attrs(
    cfg: Config,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
) -> dict[str, Any]:
    """global_attrs(cfg, name="", metrics=None, command="", invocation="") -> the store's
    global attributes: those of SPEC section 6, CF title/source/history/Conventions,
    ``metrics`` (the metric variables in record order) and the provenance
    (``sweep.provenance``: the command line, JAX and jaxlib versions, the git commit of a
    checkout). ``invocation``: the full command line (`sweep run CONFIG --set ... -o ...`),
    recorded in ``history`` and ``command_line`` (default `sweep run NAME`, ``name`` the
    config file's); ``command`` (the `sweep run` command that resumes the store, without
    -o) goes into ``run_command``."""
    from .provenance import attributes

    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    model = cfg.model.kind
    form = "full (6)-(7)" if model == "full" else f"averaged ({cfg.model.form})"
    version = software_version()
    prov = attributes(invocation or f"sweep run {name}".strip())
    return {
        "title": f"Basin map of magnetic energy localization ({cfg.control.law}, {model} model)",
        "source": f"magpend-sweep {version}: JAX fixed-step RK4 with streamed metrics",
        "history": prov.pop("history"),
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
        "metrics": [m.name for m in metrics],
        **({"run_command": command} if command else {}),
        **prov,
    }


def template(
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
):
    """template(cfg, grid, name="", metrics=None, command="", invocation="") -> lazy
    xarray.Dataset of the
    store.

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
    data = {
        v: (grid.dims, da.full(grid.shape, fills[v], dtype=dt, chunks=grid.chunks), dict(at))
        for v, (dt, at) in variables(metrics).items()
    }
    return xr.Dataset(
        data, coords=coords, attrs=global_attrs(cfg, name, metrics, command, invocation)
    )


def write_template(
    folder: str | Path,
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
) -> None:
    """write_template(folder, cfg, grid, name="", metrics=None, command="", invocation="")
    -> None: the
    template (metadata and coordinates, no chunk of data) into ``folder``.

    A metric record with ``declare_fill`` gets its fill value as _FillValue and as the zarr
    fill value (xarray then reads it, and every chunk not written yet, as missing: every
    built-in metric does, so a half-done store never reads as success = 0 where nothing was
    computed). ``done`` declares none: its 0 (not computed) is a value, the mask that tells
    computed points from missing values.
    """
    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    ds = template(cfg, grid, name, metrics, command, invocation)
    fill = {m.name: m.fill_value if m.declare_fill else None for m in metrics} | {DONE: None}
    encoding: dict[str, dict[str, Any]] = {}
    for v in variables(metrics):
        enc: dict[str, Any] = {
            "chunks": grid.chunks,
            "compressors": _compressors(),
            "chunk_key_encoding": FLAT_KEYS,
        }
        enc["_FillValue"] = fill[v]
        if fill[v] is not None:  # a chunk not written yet reads as missing too
            enc["fill_value"] = fill[v]
        encoding[v] = enc
    with _quiet_zarr():
        ds.to_zarr(
            str(folder), mode="a", compute=False, encoding=encoding, zarr_format=3,
            consolidated=True,
        )  # fmt: skip


def temp_sibling(path: str | Path) -> Path:
    """temp_sibling(path) -> a new empty folder next to ``path`` (same file system) for a
    template in the making."""
    path = Path(path)
    tmp = path.parent / f".{path.name}{TEMP_INFIX}{uuid.uuid4().hex[:12]}"
    tmp.mkdir()
    return tmp


def install_template(tmp: str | Path, store: str | Path) -> None:
    """install_template(tmp, store) -> None: move a finished template from ``tmp`` into the
    existing store folder ``store``: every entry but the root ``zarr.json`` first, then the
    root ``zarr.json`` (what makes the folder a sweep store), all fsynced; ``tmp`` is
    removed."""
    tmp, store = Path(tmp), Path(store)
    fsync_tree(tmp)
    for entry in sorted(tmp.iterdir()):
        if entry.name not in ("zarr.json", *HIDDEN):
            os.replace(entry, store / entry.name)
    fsync_dir(store)
    os.replace(tmp / "zarr.json", store / "zarr.json")
    fsync_dir(store)
    shutil.rmtree(tmp, ignore_errors=True)


def create_store(
    path: str | Path,
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    epoch: str | None = None,
    command: str = "",
    invocation: str = "",
) -> None:
    """create_store(path, cfg, grid, name="", metrics=None) -> None: write the template
    atomically.

    ``path`` is an existing folder, empty or holding only the engine's lock files (see
    ``clear_store``); the template is built in a temporary sibling (``write_template``) and
    moved in, root metadata last. ``epoch``: the token a new commit-lock file starts with (a
    random one if None).
    """
    path = Path(path)
    tmp = temp_sibling(path)
    try:
        write_template(tmp, cfg, grid, name, metrics, command, invocation)
        if not (path / EPOCH_NAME).exists():
            write_epoch_file(path, epoch or uuid.uuid4().hex)
        install_template(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def create_new_store(
    path: str | Path,
    cfg: Config,
    grid: Grid,
    name: str,
    epoch: str,
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
) -> StoreLock:
    """create_new_store(path, cfg, grid, name, epoch, metrics=None) -> the store's lock, held:
    create the store at an absent ``path`` atomically.

    The whole store (template, lock file, commit-lock file holding ``epoch``) is written into
    a temporary sibling, fsynced and renamed to ``path``: ``path`` holds a complete store or
    nothing.

    Raises
    ------
    FileExistsError
        ``path`` appeared meanwhile (nothing is left behind).
    """
    path = Path(path)
    tmp = temp_sibling(path)
    lock = StoreLock(tmp)
    try:
        lock.acquire()  # first: a folder whose lock is held is never taken for a stale one
        write_epoch_file(tmp, epoch)
        write_template(tmp, cfg, grid, name, metrics, command, invocation)
        fsync_tree(tmp)
        try:
            os.rename(tmp, path)
        except OSError as err:
            if err.errno in (errno.EEXIST, errno.ENOTEMPTY, errno.EISDIR, errno.ENOTDIR):
                raise FileExistsError(
                    errno.EEXIST, "the store appeared meanwhile", str(path)
                ) from None
            raise
        fsync_dir(path.parent)
    except BaseException:
        lock.release()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    lock.path = path / LOCK_NAME
    return lock


def remove_stale_temps(path: str | Path, min_age_s: float = 60.0) -> int:
    """remove_stale_temps(path) -> how many temporary siblings of ``path`` were removed: those
    left by creations that died (their lock is free and they are older than ``min_age_s``)."""
    path = Path(path)
    if not path.parent.is_dir():
        return 0
    n = 0
    now = time.time()
    for tmp in path.parent.glob(f".{path.name}{TEMP_INFIX}*"):
        try:
            if now - tmp.stat().st_mtime < min_age_s:
                continue
            if (tmp / LOCK_NAME).exists():
                StoreLock(tmp).acquire().release()
        except (OSError, StoreBusy):
            continue
        shutil.rmtree(tmp, ignore_errors=True)
        n += 1
    return n


def clear_store(path: str | Path) -> None:
    """clear_store(path) -> None: remove everything in the store folder except the lock files
    (a running ``StoreLock`` and the commit lock hold them: deleting them would let a second
    writer in). The root ``zarr.json`` goes first, so a folder cleared half-way is no store
    any more (``inspect_store``: incomplete)."""
    path = Path(path)
    (path / "zarr.json").unlink(missing_ok=True)
    for entry in path.iterdir():
        if entry.name in (LOCK_NAME, EPOCH_NAME):
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()
    fsync_dir(path)


def remove_partials(path: str | Path) -> int:
    """remove_partials(path) -> the number of ``*.partial`` temporary files deleted (zarr's
    own atomic writes leave them when killed; stores of earlier versions, written without
    staging, can have them anywhere)."""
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
    kind : {"absent", "empty", "incomplete", "sweep", "foreign"}
        ``incomplete``: a folder with the engine's lock files and no root ``zarr.json``, a
        creation or a clearing that did not finish (the next run starts it again, no
        --overwrite needed).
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
    entries = {p.name for p in path.iterdir()}
    if not entries - set(HIDDEN):
        return StoreInfo(path, "empty", {})
    meta_file = path / "zarr.json"
    if not meta_file.exists() and entries & {LOCK_NAME, EPOCH_NAME}:
        return StoreInfo(path, "incomplete", {})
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
    names = tuple(k for k in members if k not in dims)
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
    epoch: str,
    records: tuple[K.Metric, ...] | None = None,
) -> None:
    """write_chunk(path, grid, chunk, metrics, epoch, records=None) -> None: the chunk's block
    of every metric variable, then its ``done`` block (1), fenced by ``epoch``.

    Staged and committed through ``sweep.fencing``: nothing is visible unless ``epoch`` still
    owns the store (StoreFenced otherwise), and then every file is whole and on disk before
    ``done`` says so. Checks first that the block is exactly one zarr chunk of every array (a
    misaligned write could race another task on a shared chunk file). ``records``: the metric
    records (a sweep task's; default kernels.METRICS).
    """
    records = tuple(K.METRICS.values()) if records is None else records
    values = encode_metrics(metrics, grid.chunk_shape(chunk), records)
    values[DONE] = np.ones(grid.chunk_shape(chunk), np.uint8)
    with _quiet_zarr():
        write_chunk_fenced(
            path, grid.block_index(chunk), grid.region(chunk), values, epoch, last=DONE,
            check=check_region,
        )  # fmt: skip


# -- the lock ---------------------------------------------------------------------------------


class StoreBusy(ConfigError):
    """Another process holds the store's lock."""


class StoreLock:
    """StoreLock(path): exclusive ``fcntl.flock`` on ``<path>/.sweep.lock`` (non-blocking).

    ``acquire()`` raises StoreBusy when another process holds it. The lock belongs to the
    open file description, so the kernel drops it when the process dies (no stale lock).
    The file is never written (its content and mtime stay as they are), only locked. In a
    store that cannot be written (``read_only`` afterwards) the lock is taken on a read-only
    descriptor, or not at all when the file does not exist: nothing can be written there.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path) / LOCK_NAME
        self._fd: int | None = None
        self.read_only = False

    def acquire(self) -> StoreLock:
        try:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        except OSError as err:
            if err.errno not in (errno.EACCES, errno.EROFS, errno.EPERM):
                raise
            self.read_only = True
            try:
                fd = os.open(self.path, os.O_RDONLY | os.O_CLOEXEC)
            except FileNotFoundError:
                return self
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
