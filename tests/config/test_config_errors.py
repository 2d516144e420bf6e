"""Bad input on the command line (SPEC section 5): exit 2, one line naming the key, nothing written.

Every case runs `sweep simulate CFG -o OUT --png PNG` as a real subprocess in its own empty
folder, with OUT and PNG in sub-folders that do not exist yet (so a premature mkdir shows).
The subprocesses of the table run a few at a time (one module-scoped fixture) to keep the
suite fast; each case is still its own test.
"""

from __future__ import annotations

import importlib
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from sweep.config import ConfigError, load_config
from sweep.views.simulate import check_simulate
from tests._cli import sweep as run_sweep
from tests._cli import tree

VALID = """\
[model]
kind = "full"
magnets = "small"
[control]
law = "feedback"
[integrator]
dt = 1e-3
t_end = 0.5
[simulate]
E0 = 30.0
P0 = 0.02
Delta0 = 3.14
"""


@dataclass(frozen=True)
class Case:
    id: str
    toml: str | None  # config text; None: the config file does not exist
    key: str  # must appear in the one-line error
    args: tuple[str, ...] = ()
    png: str = "figs/traj.png"


CASES = [
    Case("unknown-top-level-key", '[modle]\nkind = "full"\n', "modle"),
    Case("unknown-nested-key", '[control]\nlaww = "none"\n', "control.laww"),
    Case("out-of-range", "[success]\ns_reach = 1.5\n", "success.s_reach"),
    Case("wrong-type", '[integrator]\ndt = "fast"\n', "integrator.dt"),
    Case("bad-enum", '[control]\nlaw = "bang_bang"\n', "control.law"),
    Case("bad-smoothing", '[model]\nfriction_smoothing = "erf"\n', "model.friction_smoothing"),
    Case(
        "smoothing-of-the-averaged-model",
        '[model]\nkind = "averaged"\nfriction_smoothing = "algebraic"\n',
        "model.friction_smoothing",
    ),
    Case("t_end-not-multiple-of-dt", "[integrator]\ndt = 0.003\nt_end = 1.0\n", "integrator.t_end"),
    Case("s_hold-above-s_reach", "[success]\ns_reach = 0.6\ns_hold = 0.8\n", "success.s_hold"),
    Case("grid-range-missing-num", "[grid]\nE0 = {start = 1.0, stop = 2.0}\n", "grid.E0.num"),
    Case(
        "grid-log-start-not-positive",
        '[grid]\nE0 = {start = 0.0, stop = 10.0, num = 3, spacing = "log"}\n',
        "grid.E0",
    ),
    Case("unknown-grid-dimension", "[grid]\nfoo = [1.0, 2.0]\n", "grid.foo"),
    Case(
        "grid-sweeps-ignored-dimension",
        '[control]\nlaw = "open_loop"\n[grid]\ni0 = [0.1, 0.2]\n',
        "grid.i0",
    ),
    Case("simulate-both-forms", "[simulate]\nE0 = 30.0\nphi1 = 0.5\n", "phi1"),
    Case("simulate-no-energy", "[simulate]\nphi1 = 0.0\n", "simulate.phi1"),
    Case("simulate-save_dt-not-multiple", VALID + "save_dt = 0.0015\n", "simulate.save_dt"),
    Case("set-bad-syntax", VALID, "control.i0", ("--set", "control.i0")),
    Case("set-unknown-key", VALID, "control.gain", ("--set", "control.gain=2")),
    Case("config-does-not-exist", None, "missing.toml"),
    Case("invalid-toml", '[model\nkind = "full"\n', "bad.toml"),
    Case("png-unknown-format", VALID, "--png", png="figs/traj.xyz"),
    Case("unknown-option", VALID, "--bogus", ("--bogus",)),
]


#: more bad configs whose one-line message is checked in-process (the CLI path is the same)
MESSAGES = [
    Case("unknown-rig-param", "[model.params]\nfoo = 1.0\n", "model.params.foo"),
    Case("out-of-range-simulate", "[simulate]\nP0 = 1.5\n", "simulate.P0"),
    Case("bad-target", "[control]\ntarget = 3\n", "control.target"),
    Case("grid-value-out-of-range", "[grid]\nP0 = [0.0, 1.5]\n", "grid.P0"),
    Case("set-bad-value", VALID, "integrator.t_end", ("integrator.t_end=abc",)),
    Case("set-empty-key", VALID, "--set", ("=3",)),
    Case(
        "t_end-not-multiple-of-averaged_dt",
        '[model]\nkind = "averaged"\n[integrator]\nt_end = 1.01\n',
        "integrator.averaged_dt",
    ),
    Case(
        "averaged-save_dt",
        VALID,
        "simulate.save_dt",
        ('model.kind="averaged"', "simulate.save_dt=0.01"),
    ),
]


@pytest.mark.parametrize("case", MESSAGES, ids=[c.id for c in MESSAGES])
def test_bad_config_message_names_the_key(case, tmp_path):
    cfg = tmp_path / "case.toml"
    cfg.write_text(case.toml)
    with pytest.raises(ConfigError) as err:
        check_simulate(load_config(cfg, list(case.args)))
    msg = str(err.value)
    assert case.key in msg and "\n" not in msg, msg


def _config_name(case: Case) -> str:
    return {"config-does-not-exist": "missing.toml", "invalid-toml": "bad.toml"}.get(
        case.id, "case.toml"
    )


def _run_case(case: Case, folder: Path):
    cfg = folder / _config_name(case)
    if case.toml is not None:
        cfg.write_text(case.toml)
    before = tree(folder)
    proc = run_sweep(
        "simulate", cfg.name, "-o", "out/traj.nc", "--png", case.png, *case.args, cwd=folder
    )
    return proc, before, tree(folder)


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    folders = {c.id: tmp_path_factory.mktemp(c.id) for c in CASES}
    with ThreadPoolExecutor(max_workers=4) as pool:
        futures = {c.id: pool.submit(_run_case, c, folders[c.id]) for c in CASES}
        return {k: (*f.result(), folders[k]) for k, f in futures.items()}


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(case, results):
    proc, before, after, folder = results[case.id]
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert case.key in lines[0], lines[0]
    assert proc.stdout == ""
    assert after == before, f"files written: {sorted(after - before)}"
    assert not (folder / "out").exists() and not (folder / "figs").exists()
    assert not (folder / "outputs").exists()


def test_a_valid_config_of_the_table_runs(tmp_path):
    """The base config of the table is good: the failures above are the edits, not the base."""
    (tmp_path / "case.toml").write_text(VALID)
    proc = run_sweep("simulate", "case.toml", "-o", "out/traj.nc", "--png", "t.png", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert (tmp_path / "out" / "traj.nc").is_file() and (tmp_path / "t.png").is_file()


def test_run_of_a_bad_config_exits_2(tmp_path):
    try:
        importlib.import_module("sweep.engine.execute")
    except ImportError:
        pytest.skip("sweep.engine.execute is not importable yet")
    (tmp_path / "case.toml").write_text(VALID + "[grid]\nE0 = {start = 1.0, stop = 2.0}\n")
    before = tree(tmp_path)
    proc = run_sweep("run", "case.toml", "-o", "store/s.zarr", cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "grid.E0.num" in lines[0], proc.stderr
    assert tree(tmp_path) == before
