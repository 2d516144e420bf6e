"""Extension points used as a newcomer would: a control law and a metric added in this file
alone (one function and one record each), swept end to end through ``run_sweep`` on real Dask
worker processes (which never import this module), and found in the store; the registry's
refusals; the integrator's tableau argument; a command registered from outside sweep.cli.

The toy law drives constant currents i1 = -i2 = +-kappa (gain kappa, option polarity), so
its i_peak is kappa exactly; the toy metric is the minimum of the coherency Q up to t_stop,
checked against a saved trajectory.
"""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np
import pytest
import xarray as xr

import kernels as K
from sweep.config import ConfigError, config_from_dict, dim_attrs
from sweep.engine.batch import evaluate_points
from sweep.engine.status import status_text
from sweep.views.simulate import simulate
from tests._cli import sweep_on_fresh_workers


def toy_currents(t, obs, gains, params, *, polarity="repel"):
    """i1 = +-kappa, i2 = -i1: constant currents whatever the state."""
    sign = 1.0 if polarity == "repel" else -1.0
    c = sign * gains["kappa"] + jnp.zeros_like(obs.E)
    return c, -c


TOY_LAW = K.ControlLaw(
    "toy_constant",
    toy_currents,
    gains=(K.Gain("kappa", "A", "toy constant coil current kappa", 0.05, ge=0.0, le=1.0),),
    options=(K.Option("polarity", ("repel", "attract"), "repel", "sign of i1"),),
    description="toy: i1 = -i2 = +-kappa",
)

TOY_METRIC = K.Metric(
    "Q_min",
    "float64",
    math.nan,
    "1",
    "minimum of the coherency index Q (23) up to t_stop",
    init=lambda st: st.Q,
    update=lambda v, st: jnp.where(st.taken, jnp.minimum(v, st.Q), v),
)

TOY_CONFIG = {
    "control": {"law": "toy_constant", "polarity": "attract"},
    "integrator": {"dt": 1e-3, "t_end": 2.0},
    "grid": {
        "E0": [10.0, 30.0],
        "P0": [0.0, 0.5],
        "Delta0": [0.5, 2.0, 3.0],
        "kappa": [0.02, 0.1],
    },
    "run": {"chunk_points": 6},
}


@pytest.fixture(scope="module")
def toys():
    """The toy records, registered for this module's tests only."""
    K.register_law(TOY_LAW)
    K.register_metric(TOY_METRIC)
    try:
        yield
    finally:
        K.METRICS.unregister("Q_min")
        K.LAWS.unregister("toy_constant")


@pytest.fixture(scope="module")
def swept(toys, tmp_path_factory):
    """The toy config swept on two fresh worker processes (a LocalCluster of its own)."""
    cfg = config_from_dict(TOY_CONFIG)
    store = tmp_path_factory.mktemp("toy") / "toy.zarr"
    report, imported = sweep_on_fresh_workers(cfg, store, "toy")
    assert report.chunks_computed == 4 and report.points_computed == 24
    assert len(imported) == 2 and all(v == [] for v in imported.values()), imported
    return cfg, store


def _all_points(cfg):
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    return {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}, coords


def test_toy_law_and_metric_swept_end_to_end_on_real_workers(swept):
    cfg, store = swept
    ds = xr.open_zarr(store)
    # the law's gain is a grid dimension with the record's attributes, after the initial
    # state (the gains of other laws, i0 and eta, are no dimensions of its sweeps)
    assert tuple(ds.dims) == ("E0", "P0", "Delta0", "kappa")
    assert (ds.kappa.attrs["units"], ds.kappa.attrs["long_name"]) == dim_attrs()["kappa"]
    assert ds.kappa.attrs["long_name"] == "toy constant coil current kappa"
    # the metric is a variable of the store with the record's attributes
    assert ds.Q_min.attrs == {"units": "1", "long_name": TOY_METRIC.long_name}
    assert ds.attrs["metrics"][-1] == "Q_min" and ds.attrs["control_law"] == "toy_constant"
    assert np.all(ds.done.values == 1)
    # the workers computed what this process computes, value for value
    points, coords = _all_points(cfg)
    shape = tuple(len(v) for v in coords.values())
    here = evaluate_points(cfg, points)
    raw = xr.open_zarr(store, mask_and_scale=False)
    for m in K.METRICS.values():
        want = np.asarray(here[m.name]).astype(m.dtype).reshape(shape)
        np.testing.assert_array_equal(raw[m.name].values, want, err_msg=m.name, strict=True)
    # ... and they used the toy law with its option: constant currents of size kappa
    ok = ds.status.values == 0
    kappa = np.broadcast_to(ds.kappa.values, shape)
    assert ok.all()
    np.testing.assert_array_equal(ds.i_peak.values, kappa)
    np.testing.assert_allclose(
        ds.coil_energy.values, 2 * 10.9 * kappa**2 * ds.t_stop.values, rtol=1e-9
    )
    repel = evaluate_points(
        config_from_dict({**TOY_CONFIG, "control": {"law": "toy_constant"}}), points
    )
    assert np.any(repel["P_min"] != here["P_min"])  # the option matters on these points
    # sweep status lists the new metric from the store's own attributes
    line = next(x for x in status_text(store).splitlines() if x.strip().startswith("Q_min"))
    assert f"min {ds.Q_min.values.min():.4g}" in line, line


def test_toy_metric_is_the_minimum_of_q_over_the_saved_trajectory(toys):
    """Q_min against Q of a trajectory saved at every step up to t_stop."""
    cfg = config_from_dict(
        {
            **TOY_CONFIG,
            "simulate": {"E0": 30.0, "P0": 0.5, "Delta0": 2.0, "save_dt": 1e-3},
            "grid": {},
        }
    )
    ds = simulate(cfg)
    t_stop = float(ds.t_stop)
    q = ds.Q.sel(t=slice(0.0, t_stop + 1e-9)).values
    assert float(ds.Q_min) == pytest.approx(q.min(), abs=1e-12)
    assert q.min() < q[0]  # the minimum is not the initial value: the update ran


def test_a_law_missing_from_the_config_tables_is_never_a_key_error(toys):
    """Every per-law rule comes from the records: the toy law's gain takes its default, a
    gain out of its record's range or swept under another law is a one-line ConfigError."""
    cfg = config_from_dict({"control": {"law": "toy_constant"}})
    assert cfg.control.gains_for(TOY_LAW) == {"kappa": 0.05}
    assert cfg.control.options_for(TOY_LAW) == {"polarity": "repel"}
    assert "kappa = 0.05" in cfg.to_toml() and "i0" not in cfg.to_toml()
    bad = [
        ({"control": {"law": "toy_constant", "kappa": 2.0}}, "control.kappa"),
        ({"control": {"law": "toy_constant", "polarity": "up"}}, "control.polarity"),
        ({"control": {"law": "feedback"}, "grid": {"kappa": [0.1, 0.2]}}, "grid.kappa"),
        ({"control": {"law": "toy_constant"}, "grid": {"kappa": [0.1, 1.5]}}, "grid.kappa"),
        ({"control": {"law": "toy_constant"}, "grid": {"i0": [0.1, 0.2]}}, "grid.i0"),
    ]
    for data, key in bad:
        with pytest.raises(ConfigError) as err:
            config_from_dict(data)
        assert key in str(err.value) and "\n" not in str(err.value), (data, err.value)


def test_unknown_names_are_errors_never_fallbacks():
    with pytest.raises(ConfigError, match=r"control\.law = 'bang'.*allowed: none, open_loop"):
        config_from_dict({"control": {"law": "bang"}})
    with pytest.raises(K.UnknownNameError, match="unknown control law 'bang'; registered: none"):
        K.Controller("bang")
    with pytest.raises(KeyError, match="unknown metric 'nope'"):
        K.METRICS["nope"]
    with pytest.raises(ValueError, match="has no option 'coils'"):
        K.Controller("feedback", coils="first")
    with pytest.raises(ValueError, match="unknown gains"):
        K.Controller("feedback").gains_of({"io": 0.3})  # a misspelt gain


def test_registry_refusals():
    with pytest.raises(ValueError, match="registered already"):
        K.register_law(K.ControlLaw("feedback", toy_currents))
    clash = K.ControlLaw("clash", toy_currents, gains=(K.Gain("i0", "mA", "other i0", 0.1),))
    with pytest.raises(ValueError, match="gain 'i0' differs"):
        K.register_law(clash)
    assert "clash" not in K.LAWS
    with pytest.raises(ValueError, match="breaks tk > 0"):
        K.Gain("tk", "s", "period", 0.0, gt=0.0)
    with pytest.raises(ValueError, match="give both init and update"):
        K.Metric("half", "float64", math.nan, "1", "x", init=lambda st: st.P)
    with pytest.raises(ValueError, match="fill 999 not a uint8"):
        K.Metric("flag", "uint8", 999, "1", "x", finish=lambda v, o: o.reached)


HEUN = K.ButcherTableau(a=((), (1.0,)), b=(0.5, 0.5), c=(0.0, 1.0), order=2)


def test_integrator_takes_its_tableau(small):
    """tableau= reaches the step: Heun's method converges with order 2 on the closed loop, the
    default is RK4 (bit for bit), and the metrics follow the tableau."""
    p = K.model_params(K.PRESETS["small"], friction_eps=1.0)
    ctrl, g = K.Controller("feedback"), K.Gains(i0=0.35)
    y0 = K.state_from_epd(30.0, 0.3, 2.0, 0.0, p.Omega)
    t_end = 2.0
    inputs, save = K.Inputs(p, g), K.SaveAt(dt=t_end)
    spec = K.Spec(K.FULL, ctrl, dt=1e-4, t_end=t_end)
    ref = K.integrate_trajectory(spec, y0, inputs, save=save).y
    dts = np.array([0.02, 0.01, 0.005])
    errs = []
    for dt in dts:
        spec = K.Spec(K.FULL, ctrl, dt=float(dt), t_end=t_end, tableau=HEUN)
        ys = K.integrate_trajectory(spec, y0, inputs, save=save).y
        errs.append(np.linalg.norm(ys[-1] - ref[-1]))
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert abs(slope - 2.0) < 0.3, (slope, errs)

    y0b = K.state_from_epd(jnp.full(4, 30.0), jnp.linspace(-0.5, 0.5, 4), 2.0, 0.0, small.Omega)
    kw = dict(dt=1e-3, t_end=3.0)
    inputs = K.Inputs(small, g)
    default = K.integrate_metrics(K.Spec(K.FULL, ctrl, **kw), y0b, inputs)
    rk4 = K.integrate_metrics(K.Spec(K.FULL, ctrl, tableau=K.RK4, **kw), y0b, inputs)
    heun = K.integrate_metrics(K.Spec(K.FULL, ctrl, tableau=HEUN, **kw), y0b, inputs)
    for name in K.METRICS:
        np.testing.assert_array_equal(default[name], rk4[name], err_msg=name)
    assert np.any(heun["P_end"] != rk4["P_end"])


def test_a_command_is_one_registered_record(capsys):
    """A command registered by any module is parsed and dispatched by sweep.cli, with the
    common --set overrides; the CLI has no list of its own."""
    from sweep import cli
    from sweep.commands import COMMANDS, Command, register_command

    def arguments(p):
        p.add_argument("word")

    def handle(args):
        if args.word == "bad":
            raise ConfigError("word = 'bad': allowed: anything else")
        print(f"echo {args.word} {args.overrides}")
        return 0

    register_command(Command("echo_test", "print a word", arguments, handle))
    try:
        assert cli.main(["echo_test", "hi", "--set", "a.b=1"]) == 0
        assert capsys.readouterr().out == "echo hi ['a.b=1']\n"
        assert cli.main(["echo_test", "bad"]) == 2
        assert "word = 'bad'" in capsys.readouterr().err
    finally:
        COMMANDS.unregister("echo_test")
    assert {"run", "status", "simulate", "plot"} <= set(COMMANDS)
