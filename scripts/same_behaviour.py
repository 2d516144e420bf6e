"""Proves that two trees of the project behave the same, bit for bit, through the CLI alone.

    python scripts/same_behaviour.py BEFORE [AFTER] [--out DIR] [--keep] [--no-text] [--only PAT]

BEFORE and AFTER are git revisions of this repository; AFTER defaults to the working tree this
script lives in (its current checkout, uncommitted changes included). A revision is checked out
with ``git worktree add --detach`` into a temporary folder, removed at the end. Example: the
refactor of issue 21 against the commit before it, ``python scripts/same_behaviour.py d86dc91``;
``python scripts/same_behaviour.py d86dc91 d86dc91`` runs one commit twice and so shows that
every case is deterministic. ``--only 'simulate:*'`` reruns some cases (fnmatch on the names
printed); ``--out DIR`` or ``--keep`` keeps each case's outputs and logs (DIR/before/CASE/...).

Every case runs once with each tree's code: a subprocess of this interpreter with
``PYTHONPATH=<tree>``, its working directory a fresh scratch folder, each tree with its own JAX
compile cache, the CLI entered through ``sweep.cli:main`` (which exists on both sides of the
refactor) and each tree's own ``configs/*.toml``, shrunk with ``--set``. Only the CLI and the
configs are used, because module paths change in the refactor. The cases:

- small grids (2 x 3 x 4 initial states, 2 x 2 gains, t_end = 5 s, 4 chunks) of the default
  config with ``sweep run``: the full model, the averaged model, multifidelity, and
  ``sweep compare``;
- uncertain configs: configs/robustness_spread.toml (a spread dimension, every sampled rig
  kept) and configs/robustness.toml (gains on the grid, the encoder's quantization);
- realism: configs/robustness_update.toml (the update period as a dimension, uncertain rigs)
  and the default config with every nominal [realism] stage;
- the 13 paper cases, ``sweep simulate`` of every configs/fig*.toml but fig13_region.toml
  (netCDF), and one of them written as zarr.

Before a case runs, ``sweep config`` of each tree must accept its ``--set`` keys and print them
with the value given (the schema of both trees has them). Each output is then compared: with
xarray (decoded variables and coordinates, their dims, shapes, dtypes, values and attributes,
and the global attributes) and raw (every zarr array of every group read with zarr, with its
metadata: dtype, chunks, fill value, codecs, dimension names, attributes; every netCDF variable
read with scipy), plus the files a zarr store holds. Values must match bitwise: NaN equals NaN,
and the bytes must be equal too (-0.0, NaN payloads). The text that ``sweep status`` prints of
a store and the metrics table of ``sweep simulate`` are compared too (``--no-text``: not).
Global attributes in IGNORED_ATTRS may differ; the report says which did, and whether only
paths, times and the version differ in them.

One line per case, then the ignored attributes that differed and the wall time of each tree.
A case that fails in a tree is reported with its stderr tail and the others still run. Exit 0
only if every case ran in both trees and everything compared is identical; 1 otherwise; 2 for
bad arguments.
"""

from __future__ import annotations

import argparse
import difflib
import fnmatch
import os
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import tomllib
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import xarray as xr
import zarr
from scipy.io import netcdf_file

#: how each tree's CLI is entered: `sweep.cli:main` is the console script before and after
CLI = "import sys; from sweep.cli import main; sys.exit(main(sys.argv[1:]))"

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

#: the small grid every default-config case runs on: 2 x 3 x 4 states x 2 x 2 gains = 96
#: points, 4 chunks of (1, 2, 4, 2, 2) (two full, two partial), 5 s of the 20 s horizon
SMALL_GRID = (
    "grid.E0=[10.0, 30.0]",
    "grid.P0=[-0.5, 0.0, 0.5]",
    "grid.Delta0={start = 0.0, stop = 6.283185307179586, num = 4, endpoint = false}",
    "grid.i0=[0.0, 0.35]",
    "grid.eta=[0.2, 1.0]",
    "integrator.t_end=5.0",
    "run.chunk_points=32",
)
#: the initial states of the small grid with the uncertain configs' shrinking (4 rigs a point)
SMALL_UNCERTAIN = (*SMALL_GRID[:3], "integrator.t_end=5.0", "uncertainty.samples=4")
#: every nominal sensor and actuator stage of [realism]
REALISM = (
    "realism.encoder_step=0.36",
    "realism.noise_std=0.05",
    "realism.update_period=0.005",
    "realism.i_max=0.3",
    "realism.coil_dynamics=true",
)
#: the paper's configs that are a region, not a trajectory (mapped by compare, not simulate)
NOT_SIMULATE = ("fig13_region.toml",)
#: the paper case also written as zarr (the other writer of `sweep simulate`)
SIMULATE_ZARR = "configs/fig13_rotating.toml"

#: seconds one CLI call may take before it counts as failed
TIMEOUT_S = 1800
#: lines of stderr shown for a failed call
TAIL_LINES = 15
#: differences listed per case (the rest counted)
MAX_DIFFS = 12


@dataclass(frozen=True)
class Case:
    """One CLI call of a tree: ``sweep COMMAND CONFIG -o OUTPUT --set ...``."""

    name: str
    command: str  # "run", "compare" or "simulate"
    config: str  # path inside the tree
    sets: tuple[str, ...] = ()
    output: str = "store.zarr"

    @property
    def folder(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]", "_", self.name)

    def argv(self, tree: Path) -> list[str]:
        args = [self.command, str(tree / self.config), "-o", self.output]
        if self.command == "simulate":
            args += ["--png", "traj.png"]  # always drawn; its bytes are not compared
        else:
            args += ["--workers", "2", "-q"]
        for item in self.sets:
            args += ["--set", item]
        return args


def sweep_cases() -> list[Case]:
    """The sweep, compare, uncertain and realism cases (SPEC sections 4-6)."""
    default = "configs/default.toml"
    return [
        Case("default", "run", default, SMALL_GRID),
        Case("averaged", "run", default, (*SMALL_GRID, 'model.kind="averaged"')),
        Case("multifidelity", "run", default, (*SMALL_GRID, 'model.kind="multifidelity"')),
        Case("compare", "compare", default, SMALL_GRID),
        Case(
            "uncertain",
            "run",
            "configs/robustness_spread.toml",
            (
                *SMALL_UNCERTAIN,
                "grid.ke_rel=[0.0, 0.2]",
                "uncertainty.keep_samples=true",
                "run.chunk_points=16",
            ),
        ),
        Case(
            "uncertain_gains",
            "run",
            "configs/robustness.toml",
            (*SMALL_UNCERTAIN, "grid.i0=[0.0, 0.35]", "grid.eta=[0.2]", "run.chunk_points=16"),
        ),
        Case(
            "realism",
            "run",
            "configs/robustness_update.toml",
            (*SMALL_UNCERTAIN, "grid.update_period=[0.001, 0.01, 0.1]", "run.chunk_points=24"),
        ),
        Case("realism_nominal", "run", default, (*SMALL_GRID, *REALISM)),
    ]


def simulate_cases(trees: list[Path]) -> list[Case]:
    """`sweep simulate` of every paper config of either tree, and one of them as zarr."""
    names = sorted(
        {p.name for tree in trees for p in (tree / "configs").glob("fig*.toml")} - set(NOT_SIMULATE)
    )
    cases = [
        Case(f"simulate:{Path(n).stem}", "simulate", f"configs/{n}", (), "traj.nc") for n in names
    ]
    cases.append(
        Case(
            f"simulate-zarr:{Path(SIMULATE_ZARR).stem}", "simulate", SIMULATE_ZARR, (), "traj.zarr"
        )
    )
    return cases


# -- running a tree ----------------------------------------------------------------------------


@dataclass
class Outcome:
    """What one case left in one tree."""

    error: str = ""  # empty: it ran
    seconds: float = 0.0
    output: Path | None = None
    texts: dict[str, str] = field(default_factory=dict)  # printed text, normalized


@dataclass
class Side:
    """One tree under test: where its code is, its scratch folder, its environment."""

    label: str  # "before" or "after"
    tree: Path
    scratch: Path
    env: dict[str, str]
    seconds: float = 0.0

    def cli(self, args: list[str], cwd: Path, log: str) -> subprocess.CompletedProcess:
        """Runs `sweep ARGS` with this tree's code in ``cwd``; keeps its stdout and stderr
        there as ``log``.stdout / ``log``.stderr."""
        try:
            proc = subprocess.run(
                [sys.executable, "-c", CLI, *args],
                cwd=cwd,
                env=self.env,
                capture_output=True,
                text=True,
                timeout=TIMEOUT_S,
                check=False,
            )
        except subprocess.TimeoutExpired as exc:
            out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else exc.stdout or ""
            err = exc.stderr.decode() if isinstance(exc.stderr, bytes) else exc.stderr or ""
            proc = subprocess.CompletedProcess(args, 124, out, err + f"\ntimed out: {TIMEOUT_S} s")
        (cwd / f"{log}.stdout").write_text(proc.stdout)
        (cwd / f"{log}.stderr").write_text(proc.stderr)
        return proc

    def normalize(self, text: str, cwd: Path) -> str:
        """``text`` with this side's paths replaced by placeholders."""
        for path, mark in ((cwd, "<cwd>"), (self.tree, "<tree>"), (self.scratch, "<scratch>")):
            for form in {str(path), str(path.resolve())}:
                text = text.replace(form, mark)
        return text


def tail(text: str, lines: int = TAIL_LINES) -> str:
    rows = text.rstrip().splitlines()[-lines:]
    return "\n".join("      | " + r for r in rows) if rows else "      | (no stderr)"


def failure(what: str, proc: subprocess.CompletedProcess) -> str:
    return f"{what} exited {proc.returncode}:\n{tail(proc.stderr or proc.stdout)}"


def parse_override(item: str) -> tuple[list[str], object]:
    """``"a.b=value"`` -> (["a", "b"], value), the value read as TOML as `--set` reads it."""
    key, raw = item.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return [p for p in key.strip().split(".") if p], value


def matches(want: object, got: object) -> bool:
    """Whether the effective config's ``got`` holds the ``--set`` value ``want`` (a table may
    gain defaults)."""
    if isinstance(want, dict):
        return isinstance(got, dict) and all(
            k in got and matches(v, got[k]) for k, v in want.items()
        )
    if isinstance(want, list):
        return isinstance(got, list) and len(got) == len(want) and all(map(matches, want, got))
    if isinstance(want, bool) or isinstance(got, bool):
        return want is got
    if isinstance(want, int | float) and isinstance(got, int | float):
        return float(want) == float(got)
    return want == got


def check_sets(side: Side, case: Case, cwd: Path) -> str:
    """ "" if `sweep config` of this tree accepts every ``--set`` of ``case`` and shows its
    value, else what it refused or lost."""
    args = ["config", str(side.tree / case.config)]
    for item in case.sets:
        args += ["--set", item]
    proc = side.cli(args, cwd, "config")
    if proc.returncode != 0:
        return failure("sweep config (the --set keys against this tree's schema)", proc)
    try:
        effective = tomllib.loads(proc.stdout)
    except tomllib.TOMLDecodeError as exc:
        return f"sweep config printed no TOML ({exc})"
    for item in case.sets:
        path, want = parse_override(item)
        node: object = effective
        for part in path:
            node = node.get(part, KeyError) if isinstance(node, dict) else KeyError
        if node is KeyError:
            return f"--set {item}: {'.'.join(path)} is not in this tree's effective config"
        if not matches(want, node):
            return f"--set {item}: the effective config has {node!r}"
    return ""


def run_case(side: Side, case: Case) -> Outcome:
    """Runs ``case`` with ``side``'s code in a fresh folder; its outputs and logs stay there."""
    cwd = side.scratch / side.label / case.folder
    cwd.mkdir(parents=True)
    start = time.perf_counter()
    outcome = Outcome()
    try:
        if case.sets and (error := check_sets(side, case, cwd)):
            outcome.error = error
            return outcome
        proc = side.cli(case.argv(side.tree), cwd, "command")
        if proc.returncode != 0:
            outcome.error = failure(f"sweep {case.command}", proc)
            return outcome
        output = cwd / case.output
        if not output.exists():
            outcome.error = f"sweep {case.command} exited 0 but wrote no {case.output}"
            return outcome
        outcome.output = output
        if case.command == "simulate":  # the metrics table; "wrote PATH" lines dropped
            lines = [r for r in proc.stdout.splitlines() if not r.startswith("wrote ")]
            outcome.texts["simulate stdout"] = side.normalize("\n".join(lines), cwd)
        else:
            status = side.cli(["status", case.output], cwd, "status")
            if status.returncode != 0:
                outcome.error = failure("sweep status", status)
                return outcome
            outcome.texts["status stdout"] = side.normalize(status.stdout, cwd)
        return outcome
    finally:
        outcome.seconds = time.perf_counter() - start
        side.seconds += outcome.seconds


# -- comparing ---------------------------------------------------------------------------------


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


def compare_case(case: Case, a: Outcome, b: Outcome, sides: tuple[Side, Side], texts: bool):
    report = Report()
    assert a.output is not None and b.output is not None
    try:
        if case.output.endswith(".zarr"):
            compare_zarr(a.output, b.output, sides, report)
        else:
            compare_netcdf(a.output, b.output, sides, report)
    except Exception as exc:  # an output one side cannot even open is a difference
        report.differ(f"comparison failed: {type(exc).__name__}: {exc}")
    if texts:
        compare_texts(a.texts, b.texts, report)
    return report


# -- trees -------------------------------------------------------------------------------------


def git(repo: Path, *args: str) -> str:
    proc = subprocess.run(
        ["git", "-C", str(repo), *args], capture_output=True, text=True, check=False
    )
    if proc.returncode != 0:
        raise RuntimeError(f"git {' '.join(args)}: {proc.stderr.strip()}")
    return proc.stdout.strip()


def describe(repo: Path, tree: Path, rev: str | None) -> str:
    head = git(tree, "rev-parse", "--short", "HEAD")
    if rev is not None:
        return f"revision {rev} = {head}"
    dirty = git(tree, "status", "--porcelain")
    return f"working tree {tree} (HEAD {head}{', with uncommitted changes' if dirty else ''})"


def check_imports(side: Side) -> str:
    """ "" if this side's subprocesses import `sweep` and `kernels` from its tree."""
    code = "import sweep, kernels; print(sweep.__file__); print(kernels.__file__)"
    proc = subprocess.run(
        [sys.executable, "-c", code],
        cwd=side.scratch,
        env=side.env,
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        return f"cannot import sweep/kernels:\n{tail(proc.stderr)}"
    root = side.tree.resolve()
    for line in proc.stdout.split():
        if not Path(line).resolve().is_relative_to(root):
            return f"imports {line}, not from {root}"
    return ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("before", metavar="BEFORE", help="git revision before the change")
    parser.add_argument(
        "after",
        metavar="AFTER",
        nargs="?",
        help="git revision after it (default: the working tree of this script)",
    )
    parser.add_argument("--out", type=Path, help="keep the outputs in this (new or empty) folder")
    parser.add_argument("--keep", action="store_true", help="keep the temporary outputs")
    parser.add_argument(
        "--no-text", action="store_true", help="compare no printed text (status, simulate)"
    )
    parser.add_argument(
        "--only",
        action="append",
        metavar="PATTERN",
        help="run only the cases whose name matches (fnmatch, repeatable; e.g. 'simulate:*')",
    )
    args = parser.parse_args(argv)

    repo = Path(__file__).resolve().parents[1]
    try:
        revs = [
            git(repo, "rev-parse", "--verify", f"{r}^{{commit}}") if r else None
            for r in (args.before, args.after)
        ]
    except RuntimeError as exc:
        print(f"same_behaviour: {exc}", file=sys.stderr)
        return 2
    if args.out is not None and args.out.exists() and any(args.out.iterdir()):
        print(
            f"same_behaviour: --out {args.out}: not empty (a store there would resume)",
            file=sys.stderr,
        )
        return 2

    temp = Path(tempfile.mkdtemp(prefix="same_behaviour."))
    scratch = args.out.resolve() if args.out is not None else temp / "outputs"
    scratch.mkdir(parents=True, exist_ok=True)
    worktrees: list[Path] = []
    try:
        sides = []
        for label, rev, name in (("before", revs[0], args.before), ("after", revs[1], args.after)):
            if rev is None:
                tree = repo
            else:
                tree = temp / "trees" / label
                git(repo, "worktree", "add", "--detach", "--quiet", str(tree), rev)
                worktrees.append(tree)
            env = dict(os.environ)
            env["PYTHONPATH"] = str(tree)
            env["MAGPEND_SWEEP_JAX_CACHE"] = str(temp / "jax_cache" / label)
            side = Side(label, tree, scratch, env)
            if error := check_imports(side):
                print(f"same_behaviour: {label}: {error}", file=sys.stderr)
                return 2
            print(f"{label}: {describe(repo, tree, name if rev else None)}")
            sides.append(side)
        return run_all((sides[0], sides[1]), texts=not args.no_text, only=args.only)
    finally:
        for tree in worktrees:
            try:
                git(repo, "worktree", "remove", "--force", str(tree))
            except RuntimeError:
                shutil.rmtree(tree, ignore_errors=True)
                subprocess.run(["git", "-C", str(repo), "worktree", "prune"], check=False)
        if args.out is None and not args.keep:
            shutil.rmtree(temp, ignore_errors=True)
        else:
            shutil.rmtree(temp / "jax_cache", ignore_errors=True)
            shutil.rmtree(temp / "trees", ignore_errors=True)
            print(f"outputs kept in {scratch}")
            if args.out is not None:
                shutil.rmtree(temp, ignore_errors=True)


def run_all(sides: tuple[Side, Side], texts: bool, only: list[str] | None = None) -> int:
    """Runs every case (or those matching ``only``) in both trees, prints one line per case;
    0 if all are identical."""
    cases = sweep_cases() + simulate_cases([s.tree for s in sides])
    if only:
        cases = [c for c in cases if any(fnmatch.fnmatchcase(c.name, p) for p in only)]
        print(f"only the cases matching {' '.join(only)}")
    print(f"{len(cases)} cases, each run with the before tree, then the after tree\n")
    print(f"{'case':<30} {'before':>8} {'after':>8}  {'result':<10} compared")
    ignored: dict[str, dict[str, bool]] = {}
    failed = 0
    for case in cases:
        missing = [s.label for s in sides if not (s.tree / case.config).is_file()]
        if missing:
            print(
                f"{case.name:<30} {'':>8} {'':>8}  {'SKIPPED':<10} "
                f"{case.config} is missing in {' and '.join(missing)}"
            )
            failed += 1
            continue
        a, b = (run_case(s, case) for s in sides)
        times = f"{a.seconds:7.1f}s {b.seconds:7.1f}s"
        errors = [(s.label, o.error) for s, o in zip(sides, (a, b), strict=True) if o.error]
        if errors:
            print(f"{case.name:<30} {times}  {'FAILED':<10} in {', '.join(e[0] for e in errors)}")
            for label, error in errors:
                print(f"    {label}: {error}")
            failed += 1
            continue
        report = compare_case(case, a, b, sides, texts)
        for key, only_volatile in report.ignored.items():
            ignored.setdefault(key, {})[case.name] = only_volatile
        what = f"{len(report.compared)} variables: {' '.join(report.compared)}"
        if texts:
            what += "; " + ", ".join(sorted(a.texts))
        if report.diffs:
            failed += 1
            print(f"{case.name:<30} {times}  {'DIFFERS':<10} {what}")
            for diff in report.diffs[:MAX_DIFFS]:
                print(f"    {diff}")
            if len(report.diffs) > MAX_DIFFS:
                print(f"    ... and {len(report.diffs) - MAX_DIFFS} more differences")
        else:
            print(f"{case.name:<30} {times}  {'identical':<10} {what}")
        sys.stdout.flush()

    print("\nignored global attributes (IGNORED_ATTRS) that differed:")
    for key, why in IGNORED_ATTRS.items():
        where = ignored.get(key, {})
        if not where:
            print(f"  {key:<17} never differed ({why})")
            continue
        kinds = "only paths, times and the version" if all(where.values()) else "content too"
        print(f"  {key:<17} differed in {len(where)} of {len(cases)} cases, {kinds} ({why})")
    for side in sides:
        print(f"wall time {side.label}: {side.seconds:.1f} s ({side.tree})")
    verdict = (
        "all cases identical" if not failed else f"{failed} of {len(cases)} cases not identical"
    )
    print(verdict)
    return 0 if not failed else 1


if __name__ == "__main__":
    sys.exit(main())
