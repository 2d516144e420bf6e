"""The config's TOML writer round-trips: for any valid config, ``Config.to_toml()`` read back
by ``load_config`` gives the same config (equal, same fingerprint, same text).

The configs are drawn over every section: model (kinds, forms, rig overrides), every
registered control law with its gains and options (and other laws' keys it ignores), step
and horizon, thresholds, grids of numbers, lists and ranges (linear, log, without endpoint)
over core and extra dimensions, both [simulate] forms, and [run].
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import kernels as K
from sweep.config import ConfigError, config_from_dict, extra_dims, load_config

unit = st.floats(0.0, 1.0, allow_nan=False)


def positive(lo=1e-6, hi=1e3):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min=True)


def values(lo, hi, max_size=4):
    """A grid entry: a number, a list of distinct numbers, or a range table."""
    number = st.floats(lo, hi, allow_nan=False, allow_infinity=False)
    # a list is written in order (an unordered list is refused, tests/config/test_reference.py)
    listed = st.lists(number, min_size=1, max_size=max_size, unique=True).map(sorted)
    spacing = st.sampled_from(["linear", "log"]) if lo > 0 else st.just("linear")
    ranged = st.builds(
        lambda a, b, n, s, e: {"start": a, "stop": b, "num": n, "spacing": s, "endpoint": e},
        number,
        number,
        st.integers(1, 4),
        spacing,
        st.booleans(),
    )
    return st.one_of(number, listed, ranged)


@st.composite
def control(draw):
    law = K.LAWS[draw(st.sampled_from(list(K.LAWS)))]
    out: dict = {"law": law.name}
    if draw(st.booleans()):
        out["target"] = draw(st.sampled_from([1, 2]))
    gains = K.gain_specs()
    for name, g in gains.items():
        if (name in law.gain_names and draw(st.booleans())) or draw(unit) < 0.15:
            lo = g.ge if g.ge is not None else (g.gt if g.gt is not None else -10.0)
            v = draw(st.floats(lo, 10.0, allow_nan=False))
            assume(not g.violation(v))
            out[name] = v
    for name, o in K.option_specs().items():
        if draw(st.booleans()):
            out[name] = draw(st.sampled_from(o.choices))
    return out, law


@st.composite
def configs(draw):
    data: dict = {}
    model: dict = {}
    if draw(st.booleans()):
        model["kind"] = draw(st.sampled_from(["full", "averaged"]))
        model["averaged_form"] = draw(st.sampled_from(["envelope", "epd"]))
        model["magnets"] = draw(st.sampled_from(["large", "small"]))
        model["friction_eps"] = draw(positive(1e-6, 1.0))
        if model["kind"] == "full":
            model["friction_smoothing"] = draw(st.sampled_from(K.FRICTION_SMOOTHINGS))
        model["phi_max"] = draw(st.floats(0.1, math.pi, allow_nan=False))
        fields = draw(st.lists(st.sampled_from(K.RIG_FIELDS), unique=True, max_size=3))
        if fields:
            model["params"] = {f: draw(positive(1e-5, 1.0)) for f in fields}
        data["model"] = model
    ctrl, law = draw(control())
    data["control"] = ctrl
    dt = draw(st.sampled_from([1e-3, 2e-3, 5e-3, 0.01, 0.05, 0.1]))
    data["integrator"] = {
        "dt": dt,
        "t_end": draw(st.integers(1, 300)) * 0.1,
        "precision": draw(st.sampled_from(["float64", "float32"])),
        "early_exit": draw(st.booleans()),
    }
    s_reach = draw(st.floats(0.01, 1.0, allow_nan=False))
    data["success"] = {
        "s_reach": s_reach,
        "s_hold": draw(st.floats(-1.0, s_reach, allow_nan=False)),
        "e_floor": draw(st.floats(0.0, 0.99, allow_nan=False)),
    }
    grid: dict = {}
    bounds = {"E0": (0.1, 50.0), "P0": (-1.0, 1.0), "Delta0": (-7.0, 7.0)}
    for dim, (lo, hi) in bounds.items():
        if draw(st.booleans()):
            grid[dim] = draw(values(lo, hi))
    for dim in law.gain_names:
        g = K.gain_specs()[dim]
        if g.sweepable and draw(st.booleans()):
            lo = g.ge if g.ge is not None else (g.gt + 1e-3 if g.gt is not None else -5.0)
            grid[dim] = draw(values(lo, 5.0))
    extra = [d for d in extra_dims() if d in K.RIG_FIELDS]
    for dim in draw(st.lists(st.sampled_from(extra), unique=True, max_size=2)):
        grid[dim] = draw(values(1e-4, 1.0, max_size=3))
    data["grid"] = grid
    if draw(st.booleans()):
        data["simulate"] = {"phi1": draw(st.floats(-1, 1)), "v2": draw(st.floats(0.1, 2))}
    else:
        data["simulate"] = {"E0": draw(positive(0.1, 50)), "save_dt": dt * draw(st.integers(1, 5))}
    data["run"] = {"chunk_points": draw(st.integers(1, 10_000)), "workers": draw(st.integers(1, 8))}
    return data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(configs())
def test_to_toml_then_load_config_gives_the_same_config(tmp_path_factory, data):
    try:
        cfg = config_from_dict(data)
    except ConfigError:  # a drawn combination the schema refuses (e.g. a log range < 0)
        assume(False)
    text = cfg.to_toml()
    path = tmp_path_factory.mktemp("rt") / "c.toml"
    path.write_text(text)
    back = load_config(path)
    assert back == cfg
    assert back.fingerprint() == cfg.fingerprint()
    assert back.to_toml() == text
    try:
        coords = cfg.grid_coords()
    except ConfigError:  # [simulate] in the angle form and no grid.E0: both refuse alike
        coords = None
    if coords is None:
        return
    again = back.grid_coords()
    assert list(coords) == list(again)
    for dim in coords:
        np.testing.assert_array_equal(coords[dim], again[dim])
