"""The store's template (metadata, coordinates, consolidated metadata), written once and
atomically; clearing and cleaning a store folder."""

from __future__ import annotations

import errno
import os
import shutil
import time
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

import kernels as K

from ..config import Config, ConfigError, describe_studies, dim_attrs, plausibility_warnings
from .digests import INTEGRITY, INTEGRITY_ATTR, MANIFEST_NAME
from .fencing import EPOCH_NAME, STAGING_NAME, fsync_dir, fsync_file, fsync_tree, write_epoch_file
from .files import quiet_zarr
from .grid import Grid
from .layout import DONE, Layout
from .lock import LOCK_NAME, StoreBusy, StoreLock
from .manifest import check_metadata, write_metadata
from .provenance import CONVENTIONS, software_version

#: the engine's own files in a store folder (not zarr nodes; kept when a store is cleared)
HIDDEN = (LOCK_NAME, EPOCH_NAME, STAGING_NAME)


#: chunk files flat in their variable's folder (c.0.1.2...): committing a chunk then creates
#: no directory (each would need its own fsync) and a store is a few folders of files
FLAT_KEYS = {"name": "default", "separator": "."}


#: prefix of the temporary sibling a new template is written into
TEMP_INFIX = ".sweep-new-"


def compressors() -> tuple:
    """Blosc zstd, then a CRC32C of the compressed bytes (checked on every read)."""
    from zarr.codecs import BloscCodec, Crc32cCodec

    return (BloscCodec(cname="zstd", clevel=3, shuffle="shuffle"), Crc32cCodec())


def _nominal(metrics: tuple[K.Metric, ...] | None) -> Layout:
    return Layout(tuple(K.METRICS.values()) if metrics is None else metrics)


def global_attrs(
    cfg: Config,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
    program: str = "sweep run",
) -> dict[str, Any]:
    """global_attrs(cfg, name="", metrics=None, command="", invocation="", program="sweep
    run") -> the store's global attributes: those of SPEC section 6, CF
    title/source/history/Conventions, ``metrics`` (the metric variables in record order) and
    the provenance (``sweep.store.provenance``: the command line, JAX and jaxlib versions, the git
    commit of a checkout). ``invocation``: the full command line (`sweep run CONFIG --set ...
    -o ...`), recorded in ``history`` and ``command_line`` (default: ``program`` and ``name``,
    the config file's); ``command`` (the command that resumes the store, without -o) goes
    into ``run_command``."""
    from .provenance import attributes

    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    model = cfg.model.kind
    form = K.MODELS[cfg.model.form].label
    version = software_version()
    prov = attributes(invocation or f"{program} {name}".strip())
    # a value outside its typical range ran with a warning: the store keeps it in its history
    stamp = prov["history"].split(" ", 1)[0]
    for line in plausibility_warnings(cfg):
        prov["history"] += f"\n{stamp} warning: {line}"
    # the realism stages and the draws' settings, where a config has them
    robustness: dict[str, Any] = dict(describe_studies(cfg))
    return {
        **robustness,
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
        INTEGRITY_ATTR: INTEGRITY,
        **({"run_command": command} if command else {}),
        **prov,
    }


def template_dataset(
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
    layout: Layout | None = None,
):
    """template_dataset(cfg, grid, name="", metrics=None, command="", invocation="",
    layout=None) -> lazy xarray.Dataset of the store.

    Coordinates with their CF attributes (``config.dim_attrs``), one variable per metric
    record (default kernels.METRICS), the layout's extra variables (``layout``: default
    the metric records alone) and ``done``, all filled lazily (nothing computed).

    Raises
    ------
    ConfigError
        A variable is named like a grid dimension or ``done``.
    """
    import dask.array as da
    import xarray as xr

    layout = layout or _nominal(metrics)
    attrs = dim_attrs()
    clash = [v for v in layout.names if v in grid.coords or v in (DONE, *layout.trailing)]
    if clash:
        raise ConfigError(f"variable names {clash} are taken by grid dimensions or {DONE!r}")
    coords = {
        d: (d, v, {"units": attrs[d][0], "long_name": attrs[d][1]}) for d, v in grid.coords.items()
    }
    for d, (size, at) in layout.trailing.items():  # held whole in every chunk
        coords[d] = (d, np.arange(size, dtype=np.int64), dict(at))
    # what a not-computed chunk reads as: the declared fill value, else 0
    data = {}
    for v, (dt, at, fill) in layout.specs().items():
        dims, shape = layout.var_dims(v, grid), layout.var_shape(v, grid)
        chunks = (*grid.chunks, *shape[len(grid.shape) :])
        data[v] = (dims, da.full(shape, 0 if fill is None else fill, dtype=dt, chunks=chunks), at)
    g_attrs = global_attrs(cfg, name, layout.metrics, command, invocation, layout.program)
    g_attrs.update(layout.attrs)
    if layout.extra:
        g_attrs["extra_variables"] = list(layout.extra)
    if layout.later:
        g_attrs["later_variable"] = layout.later
    return xr.Dataset(data, coords=coords, attrs=g_attrs)


def write_template(
    folder: str | Path,
    cfg: Config,
    grid: Grid,
    name: str = "",
    metrics: tuple[K.Metric, ...] | None = None,
    command: str = "",
    invocation: str = "",
    layout: Layout | None = None,
) -> None:
    """write_template(folder, cfg, grid, name="", metrics=None, command="", invocation="",
    layout=None) -> None: the template (metadata and coordinates, no chunk of data) into
    ``folder``.

    A variable with a declared fill value (a metric record's ``declare_fill``, an extra
    variable's fill) gets it as _FillValue and as the zarr fill value (xarray then reads it,
    and every chunk not written yet, as missing: every built-in metric does, so a half-done
    store never reads as success = 0 where nothing was computed). ``done`` declares none: its
    0 (not computed) is a value, the mask that tells computed points from missing values.
    The metadata manifest (``sweep.store.manifest``) is written last.
    """
    layout = layout or _nominal(metrics)
    ds = template_dataset(cfg, grid, name, command=command, invocation=invocation, layout=layout)
    encoding = encodings(layout.specs(), grid.chunks, layout.trailing_shapes())
    with quiet_zarr():
        ds.to_zarr(
            str(folder), mode="a", compute=False, encoding=encoding, zarr_format=3,
            consolidated=True,
        )  # fmt: skip
    write_metadata(folder)


def encodings(
    specs: Mapping[str, tuple[str, dict, Any]],
    chunks: tuple[int, ...],
    trailing: Mapping[str, tuple[int, ...]] | None = None,
) -> dict:
    """encodings(specs, chunks, trailing=None) -> the xarray zarr encoding of data variables
    {name: (dtype, attributes, declared fill or None)}: the grid's chunks (and, for a
    variable of ``trailing``, its trailing sizes whole), Blosc and CRC32C, flat chunk keys,
    the declared fill as _FillValue and zarr fill value."""
    trailing = trailing or {}
    out: dict[str, dict[str, Any]] = {}
    for v, (_, _, fill) in specs.items():
        enc: dict[str, Any] = {
            "chunks": (*chunks, *trailing.get(v, ())),
            "compressors": compressors(),
            "chunk_key_encoding": FLAT_KEYS,
            "_FillValue": fill,
        }
        if fill is not None:  # a chunk not written yet reads as missing too
            enc["fill_value"] = fill
        out[v] = enc
    return out


def add_variables(path: str | Path, grid: Grid, specs: Mapping[str, tuple[str, dict, Any]]) -> None:
    """add_variables(path, grid, specs) -> None: create (or replace, as a whole) data
    variables of the grid's dimensions and chunks in an existing store: their metadata only
    (Blosc and CRC32C, flat chunk keys, declared fills, as ``write_template``), and the root's
    consolidated metadata, fsynced. Call it holding the commit lock with a new epoch, then
    commit their chunks with ``fencing.write_chunk_fenced``; a chunk not committed reads as
    its fill value. The metadata manifest, where the store has one, is written again (the new
    variables are bound as the others); StoreDamaged (nothing written) when the documents
    are damaged."""
    import dask.array as da
    import xarray as xr
    import zarr

    path = Path(path)
    check_metadata(path).require()  # never seal damaged documents into the manifest
    with quiet_zarr():
        root = zarr.open_group(str(path), mode="r+", zarr_format=3)
        attrs = dict(root.attrs)
        for name in specs:
            if name in root:
                del root[name]
        data = {
            v: (grid.dims, da.full(grid.shape, 0 if fill is None else fill, dtype=dt,
                                   chunks=grid.chunks), dict(at))
            for v, (dt, at, fill) in specs.items()
        }  # fmt: skip
        xr.Dataset(data, attrs=attrs).to_zarr(
            str(path), mode="a", compute=False, encoding=encodings(specs, grid.chunks),
            zarr_format=3, consolidated=True,
        )  # fmt: skip
    for v in specs:
        fsync_tree(path / v)
    fsync_file(path / "zarr.json")
    fsync_dir(path)
    if (path / MANIFEST_NAME).is_dir():  # a store of an earlier version has none
        write_metadata(path)


def set_attributes(path: str | Path, attrs: Mapping[str, Any]) -> None:
    """set_attributes(path, attrs) -> None: add or replace root attributes of an existing
    store, its consolidated metadata and its metadata manifest with them, fsynced (the one
    way to change a store's attributes after its template: any other write of them reads as
    damage to `sweep status --verify`). Call it holding the commit lock with a new epoch.

    Raises
    ------
    StoreDamaged
        The documents are damaged (nothing written): `sweep repair` first.
    """
    import zarr

    path = Path(path)
    check_metadata(path).require()
    with quiet_zarr():
        root = zarr.open_group(str(path), mode="r+", zarr_format=3)
        root.attrs.update(dict(attrs))
        zarr.consolidate_metadata(str(path), zarr_format=3)
    fsync_file(path / "zarr.json")
    fsync_dir(path)
    if (path / MANIFEST_NAME).is_dir():
        write_metadata(path)


def temp_sibling(path: str | Path) -> Path:
    """temp_sibling(path) -> a new empty folder next to ``path`` resolved (links followed: on
    the file system of the folder a link points to) for a template in the making.

    Raises
    ------
    ConfigError
        ``path`` is a folder on another file system than its parent (a mount point): no
        sibling can be renamed into it.
    """
    real = Path(os.path.realpath(path))
    if real.is_dir() and real.stat().st_dev != real.parent.stat().st_dev:
        raise ConfigError(
            f"store {str(path)!r} is a mount point ({str(real)!r} is on another file system "
            "than its folder): a template cannot be moved into it atomically; use a folder "
            "inside it as the store"
        )
    tmp = real.parent / f".{real.name}{TEMP_INFIX}{uuid.uuid4().hex[:12]}"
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
    layout: Layout | None = None,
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
        write_template(tmp, cfg, grid, name, metrics, command, invocation, layout)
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
    layout: Layout | None = None,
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
        write_template(tmp, cfg, grid, name, metrics, command, invocation, layout)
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
    path = Path(os.path.realpath(path))  # where temp_sibling puts them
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
