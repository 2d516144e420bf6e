"""What is at a store path, read from its root metadata only; opening its zarr group."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError
from .digests import MANIFEST_NAME
from .fencing import EPOCH_NAME
from .files import quiet_zarr
from .grid import Grid
from .layout import ANNOTATIONS, DONE
from .lock import LOCK_NAME
from .manifest import METADATA_FILE, config_of, config_problem
from .template import HIDDEN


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
    #: a ``foreign`` folder that is a sweep store whose root document is damaged (it has the
    #: engine's manifest, or its lock files and a ``done`` array): what is wrong
    problem: str = ""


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
    except (OSError, ValueError) as err:
        return StoreInfo(path, "foreign", {}, problem=_damaged_root(path, type(err).__name__))
    attrs = meta.get("attributes", {}) if isinstance(meta, dict) else {}
    if not isinstance(attrs, dict) or "config_sha256" not in attrs:
        why = "no config_sha256 attribute"
        return StoreInfo(path, "foreign", {}, problem=_damaged_root(path, why))
    members = (meta.get("consolidated_metadata") or {}).get("metadata", {})
    done = members.get("done", {})
    shape = tuple(done.get("shape", ()))
    chunks = tuple(done.get("chunk_grid", {}).get("configuration", {}).get("chunk_shape", ()))
    dims = tuple(done.get("dimension_names", ()))
    # not the run's layout: the coordinates of trailing dimensions (``sample``), groups, and
    # the trust tools' annotations (ANNOTATIONS)
    coords = {k for k, m in members.items() if list(m.get("dimension_names") or ()) == [k]}
    names = tuple(
        k for k in members
        if k not in dims and k not in coords and "/" not in k and k not in ANNOTATIONS
    )  # fmt: skip
    return StoreInfo(path, "sweep", attrs, shape, chunks, dims, names)


def _damaged_root(path: Path, why: str) -> str:
    """What is wrong with the root document of a folder that is a damaged sweep store, or ""
    for a folder that is none."""
    ours = (path / MANIFEST_NAME / METADATA_FILE).is_file() or (
        (path / LOCK_NAME).exists() and (path / DONE / "zarr.json").is_file()
    )
    return f"zarr.json: unreadable ({why})" if ours else ""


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


def open_group(path: str | Path, mode: str = "r", *, check: bool = True):
    """open_group(path, mode="r", *, check=True) -> the store's zarr v3 group (zarr's
    warnings about consolidated metadata and the lock file silenced).

    ``check``: the ``config`` attribute must be the config ``config_sha256`` names and the
    attributes that follow from it must agree with it (``check_config``); every command
    opens a store here or through ``open_store``. Verify and repair pass False.

    Raises
    ------
    ConfigError
        ``check`` and the config attribute does not match (naming the difference).
    """
    import zarr

    with quiet_zarr():
        group = zarr.open_group(str(path), mode=mode, zarr_format=3)
    if check:
        check_config(path, dict(group.attrs))
    return group


def check_config(path: str | Path, attrs: dict[str, Any]) -> None:
    """ConfigError unless the store's ``config`` attribute is the config its
    ``config_sha256`` names and the attributes that follow from it agree (nothing for a
    root without config_sha256)."""
    problem = config_problem(attrs, path)
    if problem:
        raise ConfigError(
            f"store {str(path)!r}: {problem}; refusing to use it (`sweep status --verify "
            f"{path}` reports the damage, `sweep repair {path}` restores the attributes)"
        )


def store_t_end(attrs: dict[str, Any]) -> float:
    """The integration time of a store: its config's (when the config attribute is the one
    its config_sha256 names), else its ``t_end`` attribute, else inf."""
    import math

    cfg, _ = config_of(attrs)
    if cfg is not None:
        return float(cfg.integrator.t_end)
    try:
        return float(attrs.get("t_end", math.inf))
    except (TypeError, ValueError):
        return math.inf


def read_done(path: str | Path) -> np.ndarray:
    """read_done(path) -> the ``done`` mask (uint8, grid shape); 1 byte per point."""
    return np.asarray(open_group(path, check=False)[DONE][...])


def chunks_done(done: np.ndarray, grid: Grid) -> np.ndarray:
    """chunks_done(done, grid) -> bool per chunk: every point of its block is done."""
    return np.array([bool(np.all(done[r] == 1)) for _, r in grid.iter_regions()], dtype=bool)


def read_chunks(arr, grid: Grid, fill) -> tuple[np.ndarray, list[int]]:
    """A whole array, or, if some chunk cannot be decoded, every chunk that can (the others
    ``fill``) and the list of those that cannot."""
    try:
        return np.asarray(arr[...]), []
    except Exception:
        out = np.full(arr.shape, fill, dtype=arr.dtype)  # trailing dims: a sample dimension
        bad = []
        for chunk, region in grid.iter_regions():
            try:
                out[region] = arr[region]
            except Exception:
                bad.append(chunk)
        return out, bad


def annotation_variables(store: str | Path) -> tuple[str, ...]:
    """The annotation variables (store.ANNOTATIONS: `sweep certify`'s) the store's root
    holds, from its consolidated metadata."""
    import json

    try:
        meta = json.loads((Path(store) / "zarr.json").read_text())
    except (OSError, ValueError):
        return ()
    members = (meta.get("consolidated_metadata") or {}).get("metadata", {})
    return tuple(n for n in ANNOTATIONS if members.get(n, {}).get("node_type") == "array")
