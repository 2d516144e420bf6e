"""What the trust tools share: a store's own config, annotation variables written into a
finished store, and the summaries by region (boundary / interior cells, per coordinate value).

``sweep certify`` and ``sweep refine`` add *annotations* to a store (``store.ANNOTATIONS``:
variables and groups that are no part of a run's layout, so a later `sweep run` still resumes
the store); they are written under the store's lock, with the consolidated metadata updated so
that ``xarray.open_zarr`` sees them.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from .config import ConfigError, config_from_dict
from .labels import boundary_mask, initial_state_axes, percent, periodic_dims, share
from .store import inspect_store


def open_sweep_store(store: str | Path):
    """open_sweep_store(store) -> (StoreInfo, Config of the store, zarr group).

    Raises
    ------
    ConfigError
        ``store`` is missing, not a sweep store, or its config does not validate any more.
    """
    from .store import open_group

    info = inspect_store(store)
    if info.kind != "sweep":
        what = "does not exist" if info.kind == "absent" else "is not a sweep store"
        raise ConfigError(f"store {str(store)!r} {what}; give the path of a `sweep run` store")
    try:
        cfg = config_from_dict(tomllib.loads(str(info.attrs.get("config", ""))))
    except (ConfigError, tomllib.TOMLDecodeError) as err:
        raise ConfigError(f"store {str(store)!r}: its config does not load ({err})") from None
    return info, cfg, open_group(store)


def write_annotations(
    store: str | Path,
    arrays: Mapping[str, tuple[Sequence[str], np.ndarray, dict, object]],
    chunks: Sequence[int] | None = None,
    group: str | None = None,
    coords: Mapping[str, tuple[np.ndarray, dict]] | None = None,
    attrs: Mapping[str, object] | None = None,
) -> None:
    """write_annotations(store, arrays, chunks=None, group=None, coords=None, attrs=None).

    Writes (or replaces) variables in the store's root, or replaces its subgroup ``group``
    with them, and updates the consolidated metadata. ``arrays``: {name: (dims, values, CF
    attributes, fill value or None)} (a fill value is declared as _FillValue: xarray reads it
    as missing); ``chunks``: the zarr chunks of arrays with the store's dimensions (root
    only); ``coords``: {dim: (values, attributes)} of a subgroup's own coordinates; ``attrs``:
    the subgroup's attributes. The root's own attributes are kept as they are.
    """
    import xarray as xr
    import zarr

    from .store import _quiet_zarr

    data = {name: (tuple(d), np.asarray(v), dict(at)) for name, (d, v, at, _) in arrays.items()}
    ds = xr.Dataset(data, coords={d: (d, v, dict(at)) for d, (v, at) in (coords or {}).items()})
    with _quiet_zarr():
        if group is None:  # xarray rewrites the root's attributes with the dataset's: keep them
            root = zarr.open_group(str(store), mode="r+", zarr_format=3)
            ds.attrs = dict(root.attrs)
            for name in arrays:  # an earlier annotation of the name is replaced as a whole
                if name in root:
                    del root[name]
        else:
            ds.attrs = dict(attrs or {})
        encoding = {}
        for name, (d, _v, _, fill) in arrays.items():
            enc: dict = {"_FillValue": fill}
            if chunks is not None and group is None and len(d) == len(chunks):
                enc["chunks"] = tuple(chunks)
            encoding[name] = enc
        ds.to_zarr(
            str(store), group=group, mode="a" if group is None else "w", encoding=encoding,
            zarr_format=3, consolidated=False,
        )  # fmt: skip
        zarr.consolidate_metadata(str(store), zarr_format=3)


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


def annotation_lines(g) -> list[str]:
    """The `sweep status` lines of a store's annotations: certification and refinements."""
    out = []
    if "certified" in g:
        c = np.asarray(g["certified"][...])
        checked = c != 255
        if checked.any():
            out.append(
                f"certified        {percent(share(c[checked] == 1))} of "
                f"{int(checked.sum()):,} checked points unchanged with dt/2 and friction_eps/2 "
                f"({int((c == 0).sum()):,} flip; `sweep certify`)"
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
