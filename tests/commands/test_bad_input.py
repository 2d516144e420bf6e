"""Limits and bad input, fuzzed: every invalid config or argument of `sweep run` exits 2 with
one line naming the key (or argument) and its value, and creates or changes nothing.

The issue's own list is a table (each case once, through the real CLI in-process; a few
also as subprocesses); a Hypothesis property then generates invalid inputs of every kind:
wrong types, values out of range, NaN and inf, huge grids, too many steps, unknown keys,
malformed TOML, store and config paths that are files or folders, bad --workers, --scheduler
and --set arguments. A valid input that slipped through would start a cluster: the tests
replace the cluster by a failure, so it cannot pass as exit 2.
"""

from __future__ import annotations

import contextlib
import io
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweep import cli
from sweep.engine import execute
from tests._cli import sweep as sweep_subprocess
from tests._cli import tree

BASE = """\
[integrator]
dt = 1e-3
t_end = 0.5

[grid]
E0 = [10.0, 20.0]
P0 = 0.0
Delta0 = [0.0, 1.0]

[run]
workers = 1
"""

#: numeric keys of the config with a value that is out of their range (key, bad values)
RANGES: dict[str, list[float]] = {
    "integrator.dt": [0.0, -1e-3, 0.5],
    "integrator.t_end": [0.0, -1.0],
    "model.friction_eps": [0.0, -1e-3],
    "model.phi_max": [0.0, 4.0],
    "model.params.J": [0.0, -1.0],
    "model.params.mgs": [0.0, -0.5],
    "model.params.b": [0.0, -2.0],
    "model.params.a": [0.0],
    "model.params.ke": [-1.0],
    "success.s_reach": [0.0, 1.5],
    "success.e_floor": [1.0, -0.1],
    "control.i0": [-0.1],
    "control.tk": [0.0],
    "run.chunk_points": [0, 10**7],
    "run.workers": [0, 513, 1000],
    "limits.max_points": [0],
}
FLOAT_KEYS = [
    k for k in RANGES if k not in ("run.chunk_points", "run.workers", "limits.max_points")
]
SECTIONS = ["model", "control", "integrator", "success", "run", "simulate", "limits", "cluster"]


@dataclass
class Bad:
    """One invalid input: a config text, CLI arguments, and what the error line must name."""

    toml: str | None
    args: tuple[str, ...]
    key: str
    value: str | tuple[str, ...]  # any of these renderings of the value
    config_name: str = "case.toml"


def renderings(v) -> tuple[str, ...]:
    """How a number may be written in an error line."""
    if isinstance(v, float) and math.isnan(v):
        return ("nan",)
    if isinstance(v, float) and math.isinf(v):
        return ("inf",)
    out = {str(v), repr(v), f"{v:g}"}
    if isinstance(v, float) and v.is_integer():
        out.add(str(int(v)))
    return tuple(out)


def _guard(monkeypatch) -> None:
    def no_cluster(*a, **kw):
        raise AssertionError("a bad input started a cluster")

    monkeypatch.setattr(execute, "make_client", no_cluster)


def check(case: Bad, folder: Path) -> None:
    """Run the case in ``folder``: exit 2, one line naming key and value, no file changed."""
    cfg = folder / case.config_name
    if case.toml is not None and not cfg.exists():
        cfg.write_text(case.toml)
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    err = io.StringIO()
    out = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = cli.main(["run", str(cfg), "-o", str(folder / "out" / "s.zarr"), *case.args])
        except SystemExit as exit_:  # argparse's own errors
            rc = exit_.code
    line = err.getvalue().strip()
    assert rc == 2, f"{case}: exit {rc}\n{line}\n{out.getvalue()}"
    assert len(line.splitlines()) == 1, line
    assert case.key in line, f"{case.key!r} not in {line!r}"
    values = (case.value,) if isinstance(case.value, str) else case.value
    assert any(v in line for v in values), f"none of {values} in {line!r}"
    after = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    assert after == before, f"files changed: {set(after) ^ set(before)}"
    assert not (folder / "out").exists()


# -- the issue's list -------------------------------------------------------------------------

ISSUE = [
    Bad(BASE, ("--set", "integrator.t_end=1e12"), "integrator.t_end", "1000000000000.0"),
    Bad(BASE, ("--workers", "1000"), "--workers", "1000"),
    Bad(BASE, ("--set", "run.workers=1000"), "run.workers", "1000"),
    Bad(BASE, ("--set", "grid.E0={start=1.0, stop=2.0, num=10000}",
        "--set", "grid.Delta0={start=0.0, stop=1.0, num=100000}"), "grid", "1e+09"),
    Bad(BASE, ("--set", "grid.E0={start=1.0, stop=2.0, num=10000000}",
        "--set", "grid.Delta0={start=0.0, stop=1.0, num=10000000}",
        "--set", "grid.P0={start=0.0, stop=0.5, num=10000000}"), "grid", "1e+21"),
    Bad(BASE, ("--set", "integrator.t_end=inf"), "integrator.t_end", "inf"),
    Bad(BASE, ("--set", "integrator.dt=1e-300"), "integrator.dt", "1e-300"),
    Bad(BASE, ("--set", "model.friction_eps=inf"), "model.friction_eps", "inf"),
    Bad(BASE, ("--set", "grid.J=[0.0, 0.01]"), "grid.J", "0"),
    Bad("", (), "grid", "{}"),
    Bad(BASE, ("--scheduler", "http://127.0.0.1:8787"), "--scheduler", "http://127.0.0.1:8787"),
]  # fmt: skip


@pytest.mark.parametrize("case", ISSUE, ids=lambda c: f"{c.key}-{c.args[-1] if c.args else ''}")
def test_the_issues_bad_inputs_exit_2(case, tmp_path, monkeypatch):
    _guard(monkeypatch)
    check(case, tmp_path)


def test_a_store_path_under_a_file_and_a_foreign_file_exit_2(tmp_path, monkeypatch):
    _guard(monkeypatch)
    (tmp_path / "case.toml").write_text(BASE)
    (tmp_path / "afile").write_text("x")
    for target, what in (("afile/s.zarr", "is a file"), ("afile", "is a file")):
        err = io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
            rc = cli.main(["run", str(tmp_path / "case.toml"), "-o", str(tmp_path / target)])
        assert rc == 2 and what in err.getvalue() and "afile" in err.getvalue(), err.getvalue()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "case.toml"]


def test_a_large_sweep_needs_yes(tmp_path, monkeypatch):
    _guard(monkeypatch)
    case = Bad(BASE, ("--set", "limits.confirm_points=3"), "--yes", "4 points")
    check(case, tmp_path)
    case = Bad(BASE, ("--set", "limits.confirm_core_hours=1e-9"), "--yes", "core-hours")
    check(case, tmp_path)


def test_a_few_bad_inputs_as_real_processes(tmp_path):
    for k, case in enumerate([ISSUE[0], ISSUE[1], ISSUE[9], ISSUE[10]]):
        folder = tmp_path / f"c{k}"
        folder.mkdir()
        (folder / "case.toml").write_text(case.toml or "")
        before = tree(folder)
        r = sweep_subprocess("run", "case.toml", "-o", "out/s.zarr", *case.args, cwd=folder)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and case.key in lines[0], r.stderr
        assert tree(folder) == before


# -- generated --------------------------------------------------------------------------------

IDENT = st.text("abcdefghijklmnopqrstuvwxyz_", min_size=2, max_size=10)
WORDS = st.text("abcdefghijklmnopqrstuvwxyz", min_size=1, max_size=8).filter(
    lambda w: w not in ("inf", "nan", "true", "false")
)


def _set(key: str, literal: str) -> tuple[str, ...]:
    return ("--set", f"{key}={literal}")


@st.composite
def wrong_type(draw) -> Bad:
    key = draw(st.sampled_from(list(RANGES)))
    kind = draw(st.sampled_from(["word", "list", "table"]))
    if kind == "word":
        word = draw(WORDS)
        return Bad(BASE, _set(key, f'"{word}"'), key, word)
    if kind == "list":
        return Bad(BASE, _set(key, "[1.0, 2.0]"), key, "[1.0, 2.0]")
    return Bad(BASE, _set(key, "{x = 1}"), key, ("{x = 1}", "'x': 1"))  # TOML or Python


@st.composite
def out_of_range(draw) -> Bad:
    key = draw(st.sampled_from(list(RANGES)))
    v = draw(st.sampled_from(RANGES[key]))
    literal = repr(float(v)) if key in FLOAT_KEYS else str(int(v))
    value = float(v) if key in FLOAT_KEYS else int(v)
    return Bad(BASE, _set(key, literal), key, renderings(value))


@st.composite
def not_finite(draw) -> Bad:
    key = draw(st.sampled_from(FLOAT_KEYS))
    literal = draw(st.sampled_from(["nan", "inf", "-inf"]))
    return Bad(BASE, _set(key, literal), key, literal.lstrip("-"))


@st.composite
def non_finite_grid(draw) -> Bad:
    dim = draw(st.sampled_from(["E0", "P0", "Delta0", "i0", "eta"]))
    literal = draw(st.sampled_from(["nan", "inf", "-inf"]))
    return Bad(BASE, _set(f"grid.{dim}", f"[1.0, {literal}]"), f"grid.{dim}", literal.lstrip("-"))


@st.composite
def huge_grid(draw) -> Bad:
    nums = draw(st.lists(st.integers(10_001, 10_000_000), min_size=2, max_size=3))
    args: tuple[str, ...] = ()
    for d, n in zip(["E0", "Delta0", "P0"], nums, strict=False):
        lo = 1.0 if d == "E0" else 0.0
        args += _set(f"grid.{d}", f"{{start = {lo}, stop = {lo + 0.5}, num = {n}}}")
    return Bad(BASE, args, "limits.max_points", f"{math.prod(nums):.3g}")


@st.composite
def too_many_steps(draw) -> Bad:
    k = draw(st.integers(3, 6))  # dt = 1e-k s, t_end a whole number of seconds
    t_end = draw(st.integers(10_000_000 // 10**k + 1, 10**11 // 10**k))
    args = (*_set("integrator.dt", f"1e-{k}"), *_set("integrator.t_end", f"{t_end}.0"))
    return Bad(BASE, args, "limits.max_steps", f"integrator.t_end = {float(t_end)}")


def _known(section: str) -> set[str]:
    import kernels as K
    from sweep.config import Config

    if not section:
        return set(Config.model_fields)
    if section == "control":  # the laws' gains and options are keys too
        return {*K.CONTROL_KEYS, *K.gain_specs(), *K.option_specs()}
    return set(Config.model_fields[section].annotation.model_fields)


@st.composite
def unknown_key(draw) -> Bad:
    section = draw(st.sampled_from([*SECTIONS, ""]))
    name = draw(IDENT.filter(lambda n: n not in _known(section)))
    key = f"{section}.{name}" if section else name
    return Bad(BASE, _set(key, "1.5"), key, "1.5")


@st.composite
def bad_toml(draw) -> Bad:
    junk = draw(
        st.sampled_from(
            [
                '[model\nkind = "full"',
                'x = "unterminated',
                "= 3",
                "[grid]\nE0 = [1.0, 2.0",
                "a = 1\na = 2",
                "[[run]]\n[run]",
            ]
        )
    )
    return Bad(BASE + junk + "\n", (), "bad.toml", "not valid TOML", config_name="bad.toml")


@st.composite
def bad_argument(draw) -> Bad:
    kind = draw(st.sampled_from(["workers", "scheduler", "set"]))
    if kind == "workers":
        n = draw(st.one_of(st.integers(-(10**6), 0), st.integers(513, 10**9)))
        return Bad(BASE, ("--workers", str(n)), "--workers", str(n))
    if kind == "scheduler":
        addr = draw(st.one_of(
            st.builds(lambda p: f"http://127.0.0.1:{p}", st.integers(1, 65535)),
            st.builds(lambda w: f"{w} {w}", WORDS),
            st.builds(lambda w: f"ftp://{w}/x", WORDS)))  # fmt: skip
        return Bad(BASE, ("--scheduler", addr), "--scheduler", repr(addr))
    word = draw(WORDS)
    return Bad(BASE, ("--set", f"control.{word}"), "--set", repr(f"control.{word}"))


@st.composite
def bad_path(draw) -> Bad:
    kind = draw(st.sampled_from(["config-is-dir", "config-missing", "store-is-file"]))
    if kind == "config-is-dir":
        return Bad(None, (), "adir", "cannot read", config_name="adir")
    if kind == "config-missing":
        name = draw(IDENT) + ".toml"
        return Bad(None, (), name, "cannot read", config_name=name)
    return Bad(BASE, ("-o", "afile"), "afile", "is a file")


INVALID = st.one_of(
    wrong_type(), out_of_range(), not_finite(), non_finite_grid(), huge_grid(),
    too_many_steps(), unknown_key(), bad_toml(), bad_argument(), bad_path(),
)  # fmt: skip

#: how many generated inputs one run checks (reported in docs/RELIABILITY.md)
EXAMPLES = 300


@settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(case=INVALID)
def test_generated_bad_inputs_exit_2_name_key_and_value_and_write_nothing(case, monkeypatch):
    _guard(monkeypatch)
    with tempfile.TemporaryDirectory() as d:
        folder = Path(d)
        (folder / "adir").mkdir()
        (folder / "afile").write_text("not a store")
        if "-o" in case.args:  # the store path itself is the bad input: replace our -o
            i = case.args.index("-o")
            target = folder / case.args[i + 1]
            case = Bad(case.toml, case.args[:i] + case.args[i + 2 :], case.key, case.value)
            _check_store_arg(case, folder, target)
            return
        check(case, folder)


def _check_store_arg(case: Bad, folder: Path, target: Path) -> None:
    (folder / case.config_name).write_text(case.toml or "")
    before = {p: p.stat().st_mtime_ns for p in folder.rglob("*")}
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(["run", str(folder / case.config_name), "-o", str(target), *case.args])
    line = err.getvalue().strip()
    assert rc == 2 and len(line.splitlines()) == 1, line
    assert case.key in line and case.value in line, line
    assert {p: p.stat().st_mtime_ns for p in folder.rglob("*")} == before


def test_a_valid_input_would_not_pass_as_bad_input(tmp_path, monkeypatch):
    """The property's guard: the base config is valid, so through the CLI it reaches the
    cluster start, which the guard turns into exit 1 (and the new store is removed again)."""
    _guard(monkeypatch)
    (tmp_path / "ok.toml").write_text(BASE)
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        rc = cli.main(["run", str(tmp_path / "ok.toml"), "-o", str(tmp_path / "out" / "s.zarr")])
    assert rc == 1 and "a bad input started a cluster" in err.getvalue(), err.getvalue()
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == []
