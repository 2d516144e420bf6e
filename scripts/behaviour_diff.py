"""How scripts/same_behaviour.py compares two outputs of one case: attributes by their exact
form, variables bytewise (NaN equals NaN, -0.0 is not 0.0), zarr stores raw and through
xarray, netCDF files raw, and the printed texts line by line."""

from __future__ import annotations

import difflib
import re
import struct
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import xarray as xr
import zarr
from scipy.io import netcdf_file

#: global attributes that may differ between two runs of the same code, and why
IGNORED_ATTRS = {
    "history": "a creation timestamp, then the command line (which names each tree's config)",
    "command_line": "the command as given: the config's absolute path lies inside each tree",
    "run_command": "the command that resumes the store: it names the config inside each tree",
    "git_commit": "the commit of the tree that wrote it: the two sides are different commits",
    "git_modified": "whether that tree had uncommitted changes (a working tree often has)",
    "software_version": "the package's version, which a release may bump",
    "numerics_runs": "one line per run: its UTC time, then its numerical environment",
}
#: attributes compared after each side's own software_version is replaced by "<version>"
VERSIONED_ATTRS = ("source",)


class Side(Protocol):
    """One tree under test, as the comparison sees it: its scratch folder and how its paths
    are masked in a text."""

    scratch: Path

    def normalize(self, text: str, cwd: Path) -> str: ...


@dataclass
class Report:
    """What one case's comparison found."""

    compared: list[str] = field(default_factory=list)  # variable names
    diffs: list[str] = field(default_factory=list)
    ignored: dict[str, bool] = field(default_factory=dict)  # attr -> only paths/time/version

    def differ(self, text: str) -> None:
        if text not in self.diffs:
            self.diffs.append(text)


def canon(value: object) -> object:
    """A form of an attribute value that compares exactly: the type, and floats by their bytes
    (NaN equals NaN, -0.0 is not 0.0)."""
    if isinstance(value, np.ndarray | np.generic):
        arr = np.asarray(value)
        raw = repr(arr.tolist()) if arr.dtype.kind in "OT" else arr.tobytes()
        return (type(value).__name__, arr.dtype.str, arr.shape, raw)
    if isinstance(value, float):
        return ("float", struct.pack("<d", value))
    if isinstance(value, list | tuple):
        return (type(value).__name__, tuple(canon(v) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple((str(k), canon(v)) for k, v in sorted(value.items(), key=str)))
    return (type(value).__name__, value)


def short(value: object, width: int = 70) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def value_diff(a: object, b: object) -> str:
    """ "" if the two arrays are the same bit for bit, else what differs."""
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype != b.dtype:
        return f"dtype {a.dtype} != {b.dtype}"
    if a.shape != b.shape:
        return f"shape {a.shape} != {b.shape}"
    if a.dtype.kind in "OT":  # objects, variable-length strings: by value
        return "" if a.tolist() == b.tolist() else "values differ"
    if a.dtype.kind in "fc":
        if np.array_equal(a, b, equal_nan=True):
            neq = None
        else:
            neq = ~((a == b) | (np.isnan(a) & np.isnan(b)))
    elif a.dtype.kind in "mM":
        neq = None if np.array_equal(a.view("i8"), b.view("i8")) else a.view("i8") != b.view("i8")
    else:
        neq = None if np.array_equal(a, b) else np.asarray(a != b)
    if neq is not None:
        n = int(np.count_nonzero(neq))
        first = np.unravel_index(int(np.flatnonzero(neq)[0]), a.shape) if a.ndim else ()
        msg = f"{n} of {a.size} values differ, first at {tuple(map(int, first))}: "
        msg += f"{a[first]!r} vs {b[first]!r}"
        if a.dtype.kind in "fc":
            both = neq & np.isfinite(a) & np.isfinite(b)
            if both.any():
                msg += f", max |diff| {float(np.max(np.abs(a[both] - b[both]))):.3g}"
        return msg
    bytes_a = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
    bytes_b = np.ascontiguousarray(b).reshape(-1).view(np.uint8)
    if not np.array_equal(bytes_a, bytes_b):
        return "equal as numbers but not bytewise (-0.0 against 0.0, or NaN payloads)"
    return ""


TIMESTAMP = re.compile(r"\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}:\d{2}(\.\d+)?(Z|[+-]\d{2}:?\d{2})?")


def compare_attrs(
    where: str, a: dict, b: dict, report: Report, sides: tuple[Side, Side] | None = None
) -> None:
    """Compares two attribute dicts; with ``sides`` (global attributes) IGNORED_ATTRS are
    only noted and VERSIONED_ATTRS compared with the version masked."""
    for key in sorted(set(a) | set(b)):
        if key not in b or key not in a:
            report.differ(f"{where}: attribute {key!r} only in {'before' if key in a else 'after'}")
            continue
        va, vb = a[key], b[key]
        if sides is not None and key in VERSIONED_ATTRS:
            va = mask_version(va, a)
            vb = mask_version(vb, b)
        if canon(va) == canon(vb):
            continue
        if sides is not None and key in IGNORED_ATTRS:
            only_volatile = volatile(va, a, sides[0]) == volatile(vb, b, sides[1])
            report.ignored[key] = report.ignored.get(key, True) and only_volatile
            continue
        report.differ(f"{where}: attribute {key!r}: {short(va)} vs {short(vb)}")


def as_text(value: object) -> str:
    return value.decode(errors="replace") if isinstance(value, bytes) else str(value)


def mask_version(value: object, attrs: dict) -> object:
    version = as_text(attrs.get("software_version", ""))
    if not version or not isinstance(value, str | bytes):
        return value
    return as_text(value).replace(version, "<version>")


def volatile(value: object, attrs: dict, side: Side) -> str:
    """An ignored attribute with paths, times and the version masked (for the report)."""
    text = side.normalize(as_text(mask_version(value, attrs)), side.scratch)
    return TIMESTAMP.sub("<time>", text)


def compare_variable(where: str, va: xr.Variable, vb: xr.Variable, report: Report) -> None:
    if va.dims != vb.dims:
        report.differ(f"{where}: dims {va.dims} vs {vb.dims}")
        return
    if diff := value_diff(va.values, vb.values):
        report.differ(f"{where}: {diff}")
    compare_attrs(where, dict(va.attrs), dict(vb.attrs), report)


@contextmanager
def quiet() -> Iterator[None]:
    with warnings.catch_warnings():  # consolidated metadata, zarr v3 notes
        warnings.simplefilter("ignore")
        yield


def compare_xarray(a: xr.Dataset, b: xr.Dataset, sides: tuple[Side, Side], report: Report):
    if dict(a.sizes) != dict(b.sizes):
        report.differ(f"[xarray] dims {dict(a.sizes)} vs {dict(b.sizes)}")
    for kind, ma, mb in (
        ("coordinate", a.coords, b.coords),
        ("variable", a.data_vars, b.data_vars),
    ):
        for name in sorted(set(ma) ^ set(mb), key=str):
            report.differ(f"[xarray] {kind} {name!r} only in {'before' if name in ma else 'after'}")
        for name in sorted(set(ma) & set(mb), key=str):
            compare_variable(
                f"[xarray] {kind} {name!r}", ma[name].variable, mb[name].variable, report
            )
    compare_attrs("[xarray] global", dict(a.attrs), dict(b.attrs), report, sides)


def zarr_nodes(path: Path) -> dict[str, tuple[str, dict, dict, zarr.Array | None]]:
    """Every group and array of a zarr store: path -> (kind, metadata less attributes,
    attributes, the array)."""
    nodes: dict[str, tuple[str, dict, dict, zarr.Array | None]] = {}

    def visit(group: zarr.Group, prefix: str) -> None:
        nodes[prefix or "/"] = ("group", {}, dict(group.attrs), None)
        for name, member in sorted(group.members(), key=lambda m: m[0]):
            key = f"{prefix}/{name}".lstrip("/")
            if isinstance(member, zarr.Group):
                visit(member, key)
            else:
                meta = member.metadata.to_dict()
                meta.pop("attributes", None)
                nodes[key] = ("array", meta, dict(member.attrs), member)

    visit(zarr.open_group(str(path), mode="r"), "")
    return nodes


def store_files(path: Path) -> set[str]:
    return {str(p.relative_to(path)) for p in path.rglob("*")}


def compare_zarr(a: Path, b: Path, sides: tuple[Side, Side], report: Report) -> None:
    files_a, files_b = store_files(a), store_files(b)
    if files_a != files_b:
        report.differ(
            f"[files] only in before: {sorted(files_a - files_b)[:8]}, "
            f"only in after: {sorted(files_b - files_a)[:8]}"
        )
    with quiet():
        nodes_a, nodes_b = zarr_nodes(a), zarr_nodes(b)
        for key in sorted(set(nodes_a) ^ set(nodes_b)):
            report.differ(f"[zarr] {key!r} only in {'before' if key in nodes_a else 'after'}")
        for key in sorted(set(nodes_a) & set(nodes_b)):
            kind_a, meta_a, attrs_a, arr_a = nodes_a[key]
            kind_b, meta_b, attrs_b, arr_b = nodes_b[key]
            where = f"[zarr] {kind_a} {key!r}"
            if kind_a != kind_b:
                report.differ(f"{where}: a {kind_b} in after")
                continue
            if kind_a == "group":
                compare_attrs(where, attrs_a, attrs_b, report, sides)
                continue
            report.compared.append(key)
            for item in sorted(set(meta_a) | set(meta_b)):
                if canon(meta_a.get(item)) != canon(meta_b.get(item)):
                    report.differ(
                        f"{where}: metadata {item}: {short(meta_a.get(item))} vs "
                        f"{short(meta_b.get(item))}"
                    )
            compare_attrs(where, attrs_a, attrs_b, report)
            if diff := value_diff(arr_a[...], arr_b[...]):
                report.differ(f"{where}: raw values: {diff}")
        with xr.open_zarr(a) as ds_a, xr.open_zarr(b) as ds_b:
            compare_xarray(ds_a, ds_b, sides, report)


def netcdf_raw(path: Path) -> tuple[dict, dict, dict, int]:
    """A netCDF file as stored: dimensions, variables (dims, type, data, attributes), global
    attributes, format version."""
    with netcdf_file(path, "r", mmap=False) as f:
        variables = {
            name: (v.dimensions, v.typecode(), np.array(v.data), dict(v._attributes))
            for name, v in f.variables.items()
        }
        return dict(f.dimensions), variables, dict(f._attributes), f.version_byte


def compare_netcdf(a: Path, b: Path, sides: tuple[Side, Side], report: Report) -> None:
    dims_a, vars_a, attrs_a, version_a = netcdf_raw(a)
    dims_b, vars_b, attrs_b, version_b = netcdf_raw(b)
    if (dims_a, version_a) != (dims_b, version_b):
        report.differ(f"[netcdf] dimensions {dims_a} (v{version_a}) vs {dims_b} (v{version_b})")
    for name in sorted(set(vars_a) ^ set(vars_b)):
        report.differ(
            f"[netcdf] variable {name!r} only in {'before' if name in vars_a else 'after'}"
        )
    for name in sorted(set(vars_a) & set(vars_b)):
        (dim_a, type_a, data_a, vattrs_a), (dim_b, type_b, data_b, vattrs_b) = (
            vars_a[name],
            vars_b[name],
        )
        where = f"[netcdf] variable {name!r}"
        report.compared.append(name)
        if (dim_a, type_a) != (dim_b, type_b):
            report.differ(f"{where}: {dim_a} {type_a} vs {dim_b} {type_b}")
        elif diff := value_diff(data_a, data_b):
            report.differ(f"{where}: raw values: {diff}")
        compare_attrs(where, vattrs_a, vattrs_b, report)
    compare_attrs("[netcdf] global", attrs_a, attrs_b, report, sides)
    with quiet(), xr.open_dataset(a) as ds_a, xr.open_dataset(b) as ds_b:
        compare_xarray(ds_a.load(), ds_b.load(), sides, report)


def compare_texts(a: dict[str, str], b: dict[str, str], report: Report) -> None:
    for key in sorted(set(a) | set(b)):
        ta, tb = a.get(key, ""), b.get(key, "")
        if ta == tb:
            continue
        delta = [
            r
            for r in difflib.unified_diff(ta.splitlines(), tb.splitlines(), lineterm="", n=0)
            if r[:1] in "+-" and r[:3] not in ("+++", "---")
        ]
        report.differ(f"[text] {key}: {len(delta)} lines differ, first {short(delta[:2], 140)}")
