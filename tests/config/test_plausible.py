"""Plausibility ranges (issue 26): a value outside its key's typical range runs with exactly one
warning line naming the key, the value and the likely unit mistake, recorded in the store's
history; a value that makes a setting meaningless is refused with exit 2."""

from __future__ import annotations

import math
import tomllib
import warnings

import pytest
import zarr
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sweep.cli import build_parser
from sweep.config import (
    ConfigError,
    config_from_dict,
    load_config,
    plausibility_warnings,
    reference_markdown,
    typical_keys,
)
from sweep.store import Grid
from sweep.store.template import write_template
from tests._cli import CONFIGS
from tests._cli import sweep as run_cli

KEYS = typical_keys()
#: the encoder's hard ceiling, degrees (one radian)
RADIAN = 180.0 / math.pi


def _config(dotted: str, value: float) -> dict:
    """The smallest config that sets ``dotted`` to ``value`` and passes the other checks."""
    table, _, name = dotted.rpartition(".")
    # a small E(0): every rig of the fuzzed ranges keeps it within phi_max
    data: dict = {"simulate": {"E0": 1e-3}}
    if table == "simulate" and name in ("phi1", "phi2", "v1", "v2"):
        data = {"simulate": {name: value}}
    elif table == "control":
        law = "open_loop" if name in ("A", "B", "tk") else "feedback_decay"
        data["control"] = {"law": law, name: value}
    elif table.startswith("uncertainty.params."):
        param = table.rsplit(".", 1)[1]
        data["uncertainty"] = {"samples": 2, "params": {param: {"dist": "uniform", "rel": value}}}
    elif table == "grid" and name.endswith("_rel"):
        param = name.removesuffix("_rel")
        data["uncertainty"] = {"samples": 2, "params": {param: {"dist": "uniform", "rel": 0.1}}}
        data["grid"] = {name: value}
    else:
        node = data
        for part in table.split("."):
            node = node.setdefault(part, {})
        node[name] = value
    if name == "velocity_filter":  # it filters measured angles: an encoder stage
        data.setdefault("realism", {})["encoder_step"] = 0.36
    if name == "v_max":  # a supply limit acts through the coil's dynamics
        data.setdefault("realism", {})["coil_dynamics"] = True
    return data


@st.composite
def _values(draw, inside: bool):
    """(dotted key, a value inside or outside its typical range but inside the allowed one)."""
    dotted, t = draw(st.sampled_from(KEYS))
    name = dotted.rsplit(".", 1)[1]
    if name == "dt":  # t_end = 20 s is a whole number of steps
        n = draw(st.integers(2000, 10**6) if inside else st.integers(200, 1999))
        return dotted, 20.0 / n
    if name == "update_period":  # a whole number of dt = 1 ms, below t_end = 20 s
        k = draw(st.integers(1, 1000) if inside else st.integers(1001, 19_999))
        return dotted, k / 1000
    hi = t.hi
    lo = t.lo if t.lo is not None else (-hi if t.symmetric else 0.0)
    if inside:  # above 0 where no typical lower bound is set (tk, a period: > 0)
        value = draw(st.floats(0.0 if t.symmetric else lo, hi, exclude_min=t.lo is None))
    else:
        above = {"encoder_step": RADIAN, "rel": 0.99}.get(t.name, 100 * hi)
        ranges = [st.floats(hi * (1 + 1e-6), above)]
        if t.lo is not None:
            ranges.append(st.floats(lo * 1e-3, lo * (1 - 1e-6)))
        value = draw(st.one_of(ranges))
    if t.symmetric and draw(st.booleans()):
        value = -value
    return dotted, value


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_values(inside=True))
def test_a_value_inside_the_typical_range_gives_no_warning(case):
    dotted, value = case
    cfg = config_from_dict(_config(dotted, value))
    assert plausibility_warnings(cfg) == []


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_values(inside=False))
def test_a_value_outside_the_typical_range_gives_exactly_one_warning(case):
    dotted, value = case
    cfg = config_from_dict(_config(dotted, value))
    lines = plausibility_warnings(cfg)
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"{dotted} = {value:g}"), lines[0]
    assert "typical range" in lines[0]


def test_every_shipped_config_is_plausible():
    for path in sorted(CONFIGS.glob("*.toml")):
        assert plausibility_warnings(load_config(path)) == [], path.name


def test_the_warning_names_the_unit_mistake():
    cfg = config_from_dict({"simulate": {"Delta0": 300.0}})
    (line,) = plausibility_warnings(cfg)
    assert line.startswith("simulate.Delta0 = 300 rad ")
    assert line.endswith("angles are in radians; did you mean degrees?")
    (line,) = plausibility_warnings(config_from_dict({"control": {"i0": 350.0}}))
    assert line.startswith("control.i0 = 350 A ") and "did you mean milliamperes?" in line
    grid = config_from_dict({"grid": {"i0": [0.1, 350.0, 400.0]}})
    (line,) = plausibility_warnings(grid)  # one line per key: the farthest value
    assert line.startswith("grid.i0 = 400 A ")


@pytest.mark.parametrize(
    "data, key, words",
    [
        ({"realism": {"update_period": 100.0}}, "realism.update_period = 100 s", "t_end = 20"),
        ({"realism": {"update_period": 20.0}}, "realism.update_period = 20 s", "t_end = 20"),
        (
            {"integrator": {"t_end": 3.0}, "grid": {"update_period": [0.01, 3.0]}},
            "grid.update_period = 3 s",
            "t_end = 3",
        ),
        ({"realism": {"encoder_step": 60.0}}, "realism.encoder_step = 60 degree", "radian"),
        (
            {"uncertainty": {"params": {"ke": {"dist": "normal", "rel": 0.5}}}},
            "uncertainty.params.ke.rel = 0.5",
            "probability 2.28 %",
        ),
        (
            {"uncertainty": {"params": {"a": {"dist": "normal", "abs": 0.002}}}},
            "uncertainty.params.a.abs = 0.002",
            "allowed: abs <= 0.00156",
        ),
    ],
)
def test_a_meaningless_setting_is_refused(data, key, words):
    with pytest.raises(ConfigError) as err:
        config_from_dict(data)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(key) and words in msg, msg


def test_the_reference_states_the_typical_ranges():
    text = reference_markdown()
    assert "## Typical ranges" in text
    assert "| `simulate.Delta0` | rad | \\|Delta0\\| <= 6.283 |" in text
    assert "| `realism.update_period` | s | update_period <= 1 |" in text


def test_the_store_history_records_the_warning(tmp_path):
    cfg = config_from_dict(
        {"grid": {"E0": 10.0, "P0": 0.0, "Delta0": [0.0, 300.0], "i0": 0.35, "eta": 0.2}}
    )
    store = tmp_path / "s.zarr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        write_template(store, cfg, Grid.from_config(cfg), "s.toml")
    history = zarr.open_group(store, mode="r").attrs["history"]
    lines = history.splitlines()
    assert len(lines) == 2 and "created by" in lines[0]
    assert lines[1].endswith(plausibility_warnings(cfg)[0]) and "warning: grid.Delta0" in lines[1]


def test_cli_warns_once_and_refuses_with_exit_2(tmp_path, capsys):
    """A config with Delta0 in degrees: `sweep config` (a subprocess) and `sweep simulate`
    (in-process, the same handler as the console script's) run with one warning line; an
    update period beyond t_end exits 2 with one line."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        '[model]\nkind = "averaged"\n[integrator]\nt_end = 2.0\n'
        "[simulate]\nE0 = 10.0\nP0 = 0.02\nDelta0 = 300.0\nsave_dt = 0.5\n"
    )
    line = (
        "sweep: warning: simulate.Delta0 = 300 rad is outside the typical range |Delta0| <= "
        "6.283: angles are in radians; did you mean degrees?"
    )
    proc = run_cli("config", cfg, cwd=tmp_path)
    assert proc.returncode == 0 and proc.stderr.splitlines() == [line], proc.stderr
    args = build_parser().parse_args(
        ["simulate", str(cfg), "-o", str(tmp_path / "t.nc"), "--png", str(tmp_path / "t.png")]
    )
    assert args.handler(args) == 0
    warned = [ln for ln in capsys.readouterr().err.splitlines() if "warning" in ln]
    assert warned == [line]
    bad = run_cli("config", cfg, "--set", "realism.update_period=2.0", cwd=tmp_path)
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
    assert "realism.update_period = 2 s is at or above integrator.t_end = 2 s" in bad.stderr
    assert tomllib.loads(cfg.read_text())["simulate"]["Delta0"] == 300.0
