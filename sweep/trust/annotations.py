"""What the trust tools share: a store's own config, annotations written into a finished
store, and the summaries by region (boundary / interior cells, per coordinate value).

``sweep certify`` and ``sweep refine`` add *annotations* to a store (``store.ANNOTATIONS``:
variables and groups that are no part of a run's layout, so a later `sweep run` still resumes
the store). They are written holding the store's lock, under an epoch of their own
(``sweep.store.fencing``: taking it fences every task of an earlier run), and replace the
store's earlier annotation as one unit (``sweep.store.swap``): staged whole in the store's
staging folder, checksummed (Blosc and CRC32C), then swapped in by one rename of the root
metadata, so a kill at any moment leaves the old annotation or the new one.
``write_annotations`` writes root variables with the store's dimensions and chunks (verified
by `sweep status --verify` and by every resume, a damaged chunk deleted by the repair: it then
reads as not annotated); ``write_group`` writes a whole subgroup.
"""

from __future__ import annotations

import os
import shutil
import tomllib
import uuid
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from ..config import REALISM_DIMS, ConfigError, config_from_dict, study_dims
from ..engine.status import register_status_section
from ..store import inspect_store
from .basins import boundary_mask, initial_state_axes, percent, periodic_dims, share


def open_sweep_store(store: str | Path):
    """open_sweep_store(store) -> (StoreInfo, Config of the store, zarr group).

    Raises
    ------
    ConfigError
        ``store`` is missing, not a sweep store, or its config does not validate any more.
    """
    from ..store import open_group

    info = inspect_store(store)
    if info.kind != "sweep":
        what = "does not exist" if info.kind == "absent" else "is not a sweep store"
        raise ConfigError(f"store {str(store)!r} {what}; give the path of a `sweep run` store")
    try:
        cfg = config_from_dict(tomllib.loads(str(info.attrs.get("config", ""))))
    except (ConfigError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"store {str(store)!r}: its config does not load ({err})") from None
    return info, cfg, open_group(store)


def require_nominal(cfg, what: str, store: str | Path | None = None, realism: bool = False) -> None:
    """require_nominal(cfg, what, store=None, realism=False) -> None if ``cfg`` is a nominal
    sweep of the ideal loop (``realism``: or of the nominal rig with [realism], whose points
    the caller recomputes with their grid index keying the noise); ConfigError naming the key
    otherwise: ``what`` (`sweep certify`, `sweep refine`, `sweep compare`) recomputes single
    points of one rig and reads 0/1 labels, while an [uncertainty] store holds success
    probabilities and [realism] noise is keyed by the grid index."""

    allowed = set(REALISM_DIMS) if realism else set()
    keys = [k for k in ("uncertainty", "realism") if getattr(cfg, k) is not None]
    keys = [k for k in keys if not (realism and k == "realism")]
    keys += [f"grid.{d}" for d in study_dims() if d in cfg.grid.entries() and d not in allowed]
    if keys:
        where = f"store {str(store)!r}" if store is not None else "the config"
        raise ConfigError(
            f"{what}: {where} has {keys[0]} (a robustness study); {what} works on nominal "
            "sweeps of the ideal loop only (read a study with `sweep status` and `sweep plot "
            "--var success_prob`)"
        )


def annotation_epoch(store: str | Path) -> str:
    """annotation_epoch(store) -> a new epoch of the store, taken under its commit lock (the
    caller holds the store's lock); staging left by dead tasks is cleared and what a killed
    annotation writer left beside the annotations removed (``store.settle_annotations``).

    Raises
    ------
    RuntimeError
        The store is read-only.
    """
    from ..store import clear_staging, commit_lock, new_epoch, settle_annotations

    with commit_lock(store) as fd:
        if fd is None or not os.access(store, os.W_OK):
            raise RuntimeError(f"store {str(store)!r} is read-only; nothing written")
        epoch = new_epoch(fd)
        clear_staging(store)
        settle_annotations(store)
    return epoch


def _all_fill(values: np.ndarray, fill) -> bool:
    if fill is None:
        return False
    if isinstance(fill, float) and np.isnan(fill):
        return bool(np.all(np.isnan(values)))
    return bool(np.all(values == fill))


@contextmanager
def _staging(store: Path) -> Iterator[Path]:
    """A new folder in the store's staging folder, removed afterwards."""
    from ..store import STAGING_NAME

    folder = store / STAGING_NAME / uuid.uuid4().hex
    try:
        folder.mkdir(parents=True)
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def _key_encoding(separator: str) -> dict:
    return {"name": "default", "separator": separator}


def write_annotations(
    store: str | Path, grid, arrays: Mapping[str, tuple[np.ndarray, dict, Any]]
) -> None:
    """write_annotations(store, grid, arrays) -> None: root annotation variables with the
    store's dimensions and chunks, replacing the store's as one unit.

    ``arrays``: {name: (values of the grid's shape, CF attributes, declared fill value)}; the
    fill value (_FillValue: xarray reads it as missing) marks points not annotated, and a
    chunk that holds only fill values in every variable is not written at all. Call it
    holding the store's lock: under a new epoch, the variables are staged whole (Blosc and
    CRC32C, every chunk checksummed) and swapped in for the old ones
    (``store.install_annotations``): a kill at any moment leaves the old unit or the new.
    """
    import dask.array as da
    import xarray as xr
    import zarr

    from ..store import encodings, fsync_tree, install_annotations, new_separators, quiet_zarr

    store = Path(store)
    specs = {n: (str(np.asarray(v).dtype), dict(at), fill) for n, (v, at, fill) in arrays.items()}
    epoch = annotation_epoch(store)
    seps = new_separators(store, specs)
    encoding = encodings(specs, grid.chunks)
    for name, enc in encoding.items():
        enc["chunk_key_encoding"] = _key_encoding(seps[name])
    data = {
        n: (grid.dims, da.full(grid.shape, 0 if fill is None else fill, dtype=dt,
                               chunks=grid.chunks), at)
        for n, (dt, at, fill) in specs.items()
    }  # fmt: skip
    with _staging(store) as folder, quiet_zarr():
        xr.Dataset(data).to_zarr(
            str(folder), mode="w", compute=False, encoding=encoding, zarr_format=3,
            consolidated=False,
        )  # fmt: skip
        with zarr.config.set({"array.write_empty_chunks": True}):
            staged = zarr.open_group(str(folder), mode="r+", zarr_format=3)
            for _, region in grid.iter_regions():
                values = {n: np.asarray(v)[region] for n, (v, _, _) in arrays.items()}
                if all(_all_fill(values[n], arrays[n][2]) for n in values):
                    continue  # nothing annotated here: the chunk reads as its fill value
                for n, v in values.items():
                    staged[n][region] = v
        fsync_tree(folder)
        install_annotations(store, folder, tuple(arrays), epoch)


def write_group(store: str | Path, group: str, ds) -> None:
    """write_group(store, group, ds) -> None: the dataset ``ds`` as the store's subgroup
    ``group`` (a path such as "refine/E0-P0"), replacing an earlier one as a whole.

    Staged in the store's staging folder (Blosc and CRC32C), fsynced, then swapped in for
    the old group (``store.install_annotations``; the root's consolidated metadata describes
    it, so ``xarray.open_zarr(store, group=...)`` finds it): a kill at any moment leaves the
    old group or the new. Call it holding the store's lock.
    """
    from ..store import compressors, fsync_tree, install_annotations, new_separators, quiet_zarr

    store = Path(store)
    epoch = annotation_epoch(store)
    seps = new_separators(store, [f"{group}/{v}" for v in ds.variables])
    encoding = {
        v: {"compressors": compressors(), "chunk_key_encoding": _key_encoding(seps[f"{group}/{v}"])}
        for v in ds.variables
    }
    with _staging(store) as folder, quiet_zarr():
        ds.to_zarr(str(folder.joinpath(*group.split("/"))), mode="w", encoding=encoding,
                   zarr_format=3, consolidated=False)  # fmt: skip
        fsync_tree(folder)
        install_annotations(store, folder, (group,), epoch)


def boundary_of(labels: np.ndarray, dims: Sequence[str], coords: Mapping[str, np.ndarray]):
    """boundary_of(labels, dims, coords) -> bool map of basin-boundary cells: a grid
    neighbour along an initial-state dimension (E0, P0, Delta0; Delta0 periodic over a full
    turn) has the other label."""
    axes = initial_state_axes(dims, labels.shape)
    periodic = tuple(dims.index(d) for d in periodic_dims(coords))
    return boundary_mask(labels, axes, periodic)


def by_value_table(
    title: str,
    dims: Sequence[str],
    coords: Mapping[str, np.ndarray],
    bad: np.ndarray,
    where: np.ndarray,
    boundary: np.ndarray,
    names: Sequence[str],
    what: str = "disagree",
) -> list[str]:
    """Share of ``bad`` points per value of each dimension in ``names`` (among ``where``),
    overall, in boundary and in interior cells."""
    out = [title]
    for name in names:
        if name not in dims or len(coords[name]) < 2:
            continue
        ax = dims.index(name)
        out.append(f"  by {name}: {'value':>10} {'points':>8} {what:>9} {'boundary':>9} "
                   f"{'interior':>9}")  # fmt: skip
        for k, v in enumerate(coords[name]):
            sl = [slice(None)] * bad.ndim
            sl[ax] = k
            sl = tuple(sl)
            w, b, bd = where[sl], bad[sl], boundary[sl]
            out.append(
                f"  {'':>{len(name) + 4}}{v:>10.4g} {int(w.sum()):>8} {percent(share(b, w)):>9} "
                f"{percent(share(b, w & bd)):>9} {percent(share(b, w & ~bd)):>9}"
            )
    return out


def point_label(dims: Sequence[str], coords: Mapping[str, np.ndarray], index) -> str:
    """ "E0=12 P0=-0.3 ..." of a grid multi-index (dimensions of one value left out)."""
    return " ".join(
        f"{d}={coords[d][i]:.4g}" for d, i in zip(dims, index, strict=True) if len(coords[d]) > 1
    )


def annotation_lines(g, grid=None) -> list[str]:
    """The `sweep status` lines of a store's annotations: certification and refinements
    (``grid``: the store's; chunks that cannot be read are counted apart)."""
    out = []
    if "certified" in g:
        if grid is None:
            c, bad = np.asarray(g["certified"][...]), []
        else:
            from ..store import read_chunks

            c, bad = read_chunks(g["certified"], grid, 255)
        checked = c != 255
        if checked.any():
            out.append(
                f"certified        {percent(share(c[checked] == 1))} of "
                f"{int(checked.sum()):,} checked points unchanged with dt/2 and friction_eps/2 "
                f"({int((c == 0).sum()):,} flip; `sweep certify`"
                + (
                    "; interrupted: the same command finishes it)"
                    if g["certified"].attrs.get("complete") is False
                    else ")"
                )
                + (f"; {len(bad)} chunks of it cannot be read" if bad else "")
            )
    if "refine" in g:
        for name, sub in _groups(g["refine"]):
            a = dict(sub.attrs)
            if "levels" not in a:
                continue
            out.append(
                f"refined          refine/{name}: {a.get('levels')} levels, "
                f"{a.get('evaluations_total', '?')} evaluations for a {a.get('fine_shape')} map "
                f"({a.get('boundary_points', '?')} boundary points; `sweep refine`)"
            )
    return out


def _groups(group, prefix: str = ""):
    """(path, group) of every subgroup holding arrays, depth first."""
    import zarr

    for name, node in sorted(group.members(), key=lambda kv: kv[0]):
        if isinstance(node, zarr.Group):
            path = f"{prefix}{name}"
            if any(isinstance(v, zarr.Array) for _, v in node.members()):
                yield path, node
            yield from _groups(node, path + "/")


# `sweep status` prints the annotations of every store that has them
register_status_section("annotations", annotation_lines)
