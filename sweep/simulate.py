"""`sweep simulate`: one trajectory of the configured model, its metrics and a time-history figure.

``simulate(cfg)`` returns the trajectory as an xarray Dataset (SPEC section 6, "Trajectory output
of simulate"): dimension ``t`` (s); ``phi1, v1, phi2, v2`` (rad, rad/s); ``E`` (trace of the
energy matrix (9), rad^2/s^2), ``P``, ``Q`` (13), ``Delta`` (rad); the coil currents ``i1, i2``
(A) of the control law on the saved states; and the SPEC section 3 metrics as scalar variables,
computed by ``kernels.integrate_metrics`` on the same initial state (a batch of one), so they are
exactly what a sweep would store for this point. ``cli_simulate(args)`` validates everything
first, then writes the dataset (netCDF, or zarr v3 when the path ends in ``.zarr``) and the PNG.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import warnings
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

import kernels as K

from .batch import Problem, gains, initial_states, rig_params, thresholds
from .config import Config, ConfigError, load_config
from .store import VARIABLES

#: (units, long_name) of the SPEC section 3 metrics: the store's own table, one source
METRIC_ATTRS: dict[str, tuple[str, str]] = {
    k: (VARIABLES[k][1]["units"], VARIABLES[k][1]["long_name"]) for k in K.METRIC_NAMES
}

_SERIES_ATTRS: dict[str, tuple[str, str]] = {
    "phi1": ("rad", "angle of pendulum 1"),
    "v1": ("rad s-1", "angular velocity of pendulum 1"),
    "phi2": ("rad", "angle of pendulum 2"),
    "v2": ("rad s-1", "angular velocity of pendulum 2"),
    "E": ("rad2 s-2", "total excitation E, trace of the energy matrix (9)"),
    "P": ("1", "energy distribution P = (E11 - E22) / E, eq. (13)"),
    "Q": ("1", "coherency index Q = cos(Delta), eq. (23)"),
    "Delta": ("rad", "phase shift Delta of pendulum 2 ahead of pendulum 1"),
    "i1": ("A", "current of coil 1 (positive repels)"),
    "i2": ("A", "current of coil 2 (positive repels)"),
}

_ANGLES = ("phi1", "v1", "phi2", "v2")


def software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("magpend-sweep")
    except PackageNotFoundError:
        return "unknown"


def save_dt_of(cfg: Config) -> float:
    """The saving interval (s): simulate.save_dt as given; left at its default (0.01 s) it
    becomes the model's step where the model steps more coarsely (the averaged model's
    integrator.averaged_dt), so that `--set model.kind='averaged'` just works."""
    s = cfg.simulate
    if "save_dt" not in s.model_fields_set and not _whole(s.save_dt, cfg.model_dt):
        return max(s.save_dt, cfg.model_dt)
    return s.save_dt


def check_simulate(cfg: Config) -> None:
    """Raise ConfigError for a [simulate] case that cannot run: save_dt not a whole number of
    the model's steps (integrator.dt, or integrator.averaged_dt for the averaged model) or not
    dividing t_end, or an initial state without energy."""
    t_end, save_dt = cfg.integrator.t_end, save_dt_of(cfg)
    step = "dt" if cfg.model.kind == "full" else "averaged_dt"  # the key to name
    dt = cfg.model_dt
    if not _whole(save_dt, dt):
        raise ConfigError(
            f"simulate.save_dt = {save_dt} must be a whole multiple of the {cfg.model.kind} "
            f"model's step integrator.{step} = {dt}"
        )
    if not _whole(t_end, save_dt):
        raise ConfigError(
            f"simulate.save_dt = {save_dt} must divide integrator.t_end = {t_end} into whole saves"
        )
    s = cfg.simulate
    if s.uses_angles and not any((s.phi1, s.v1, s.phi2, s.v2)):
        raise ConfigError(
            "simulate.phi1, v1, phi2, v2 are all 0: that initial state has no energy; "
            "give a nonzero angle or velocity"
        )


def _whole(a: float, b: float) -> bool:
    n = round(a / b)
    return n >= 1 and abs(n * b - a) <= 1e-9 * max(1.0, a)


def initial_state(cfg: Config, prob: Problem, params: K.ModelParams) -> jax.Array:
    """initial_state(cfg, prob, params) -> (n_state,) initial state of the configured model.

    From [simulate] E0, P0, Delta0 via the inverse map (15) at delta = 0 (sweep.batch), or from
    phi1, v1, phi2, v2 given directly: converted to envelopes at t = 0 for the averaged model,
    and on to (E, P, Delta) for its (17) form.
    """
    s = cfg.simulate
    if not s.uses_angles:
        y0 = initial_states(
            prob.model,
            jnp.asarray(s.E0, prob.dtype),
            jnp.asarray(s.P0, prob.dtype),
            jnp.asarray(s.Delta0, prob.dtype),
            params.Omega,
        )
        return jnp.asarray(y0, prob.dtype)
    y = jnp.asarray([s.phi1, s.v1, s.phi2, s.v2], prob.dtype)
    if prob.model.name == "full":
        return y
    w = K.envelope_from_state(y, params.Omega)
    if prob.model.name == "envelope":
        return jnp.asarray(w, prob.dtype)
    return jnp.asarray(jnp.stack(K.epd_from_envelope(w)), prob.dtype)


@partial(jax.jit, static_argnames=("model", "controller"))
def _series(model: K.Model, controller: K.Controller, t, y, params, g) -> dict[str, jax.Array]:
    """The saved time series of a trajectory y (T, n_state) at times t (T,), in one jit.

    E, P, Q by the model's observation (9), (13); i1, i2 by the control law on them; Delta and
    phi1, v1, phi2, v2: the full model's own; for the envelope form z_j = w_j exp(-i Omega t),
    phi_j = Re z_j / Omega, v_j = Im z_j; for the (E, P, Delta) form the map (15) with the fast
    phase delta integrated from (18) by the trapezoid rule.
    """
    ys = y.T
    E, P, Q = model.observe(ys, params)
    i1, i2 = controller.currents(t, E, P, Q, g)
    i1, i2 = jnp.broadcast_to(i1, t.shape), jnp.broadcast_to(i2, t.shape)
    W = params.Omega
    if model.name == "full":
        state = ys
    elif model.name == "envelope":
        rot = jnp.exp(-1j * W * t)
        z1 = (ys[0] + 1j * ys[1]) * rot
        z2 = (ys[2] + 1j * ys[3]) * rot
        state = jnp.stack([z1.real / W, z1.imag, z2.real / W, z2.imag])
    else:
        rate = K.fast_phase_rate(ys, params, i1)
        steps = 0.5 * (rate[1:] + rate[:-1]) * jnp.diff(t)
        delta = jnp.concatenate([jnp.zeros(1, t.dtype), jnp.cumsum(steps)])
        state = K.state_from_epd(ys[0], ys[1], ys[2], delta, W)
    if model.name == "epd":
        Delta = jnp.mod(ys[2], 2.0 * jnp.pi)
    else:
        Delta = K.phase_shift(state, W)
    out = dict(zip(_ANGLES, state, strict=True))
    return out | {"E": E, "P": P, "Q": Q, "Delta": Delta, "i1": i1, "i2": i2}


def _setup(cfg: Config):
    check_simulate(cfg)
    prob = Problem.from_config(cfg)
    params = K.model_params(rig_params(cfg), cfg.model.friction_eps)
    params = jax.tree_util.tree_map(lambda v: jnp.asarray(v, prob.dtype), params)
    return prob, params, gains(cfg), initial_state(cfg, prob, params)


def _metrics(cfg: Config, prob: Problem, params, g, y0) -> dict[str, np.ndarray]:
    return K.integrate_metrics(
        prob.model,
        prob.controller,
        y0[:, None],
        params,
        g,
        dt=prob.dt,
        t_end=prob.t_end,
        thresholds=thresholds(cfg),
        early_exit=cfg.integrator.early_exit,
    )


def simulate_metrics(cfg: Config) -> dict[str, np.ndarray]:
    """simulate_metrics(cfg) -> the SPEC section 3 metrics of the [simulate] trajectory, as
    0-d numpy arrays (no time series: the cheap path of ``simulate``)."""
    return {k: v[0] for k, v in _metrics(cfg, *_setup(cfg)).items()}


def simulate(cfg: Config, name: str = "simulate") -> xr.Dataset:
    """simulate(cfg, name) -> Dataset: the [simulate] trajectory and its metrics.

    ``name`` (e.g. the config stem) goes into the title. Raises ConfigError for a case that
    cannot run (see ``check_simulate``).
    """
    prob, params, g, y0 = _setup(cfg)
    t, y = K.integrate_trajectory(
        prob.model,
        prob.controller,
        y0,
        params,
        g,
        dt=prob.dt,
        t_end=prob.t_end,
        save_dt=save_dt_of(cfg),
    )
    metrics = _metrics(cfg, prob, params, g, y0)
    series = _series(prob.model, prob.controller, jnp.asarray(t), jnp.asarray(y), params, g)

    data_vars = {}
    for k, v in series.items():
        units, long_name = _SERIES_ATTRS[k]
        attrs = {"units": units, "long_name": long_name}
        if k in _ANGLES and prob.model.name != "full":
            attrs["comment"] = f"reconstructed from the {prob.model.name} state"
        data_vars[k] = xr.Variable(("t",), np.asarray(v, np.float64), attrs)
    for k in K.METRIC_NAMES:
        units, long_name = METRIC_ATTRS[k]
        attrs = {"units": units, "long_name": long_name}
        value = metrics[k][0]
        if k == "status":
            attrs["flag_values"] = np.array(list(K.STATUS_MEANINGS), dtype=np.int8)
            attrs["flag_meanings"] = " ".join(K.STATUS_MEANINGS.values())
            value = np.int8(value)
        data_vars[k] = xr.Variable((), value, attrs)

    c = cfg.control
    law = c.law + (f" (coils {c.coils})" if c.law == "open_loop" else "")
    attrs = {
        "title": f"{name}: {prob.model.name} model, law {law}, target pendulum {c.target}",
        "Conventions": "CF-1.8",
        "source": f"magpend-sweep {software_version()} (sweep simulate)",
        "config": cfg.to_toml(),
        "config_sha256": cfg.fingerprint(),
        "software_version": software_version(),
        "model": prob.model.name,
        "control_law": c.law,
        "magnets": cfg.model.magnets,
        "target": np.int32(c.target),
        "dt": prob.dt,
        "t_end": prob.t_end,
        "save_dt": save_dt_of(cfg),
        "s_reach": cfg.success.s_reach,
        "s_hold": cfg.success.s_hold,
        "e_floor": cfg.success.e_floor,
    }
    coords = {"t": xr.Variable(("t",), t, {"units": "s", "long_name": "time"})}
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


# -- CLI -------------------------------------------------------------------------------------


def _check_png(path: Path) -> None:
    from matplotlib.figure import Figure

    allowed = Figure().canvas.get_supported_filetypes()
    ext = path.suffix.lstrip(".").lower()
    if ext not in allowed:
        raise ConfigError(
            f"--png {str(path)!r}: unknown figure format {ext or '(none)'!r}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )


def _check_out(out: Path) -> None:
    """Refuse to replace a folder that is not an earlier `sweep simulate` output (a sweep
    store, say): a trajectory only ever replaces a trajectory."""
    if not out.is_dir():
        return
    source = ""
    if out.suffix == ".zarr":
        try:
            with warnings.catch_warnings():  # a foreign store may lack consolidated metadata
                warnings.simplefilter("ignore")
                with xr.open_zarr(out) as old:
                    source = str(old.attrs.get("source", ""))
        except Exception:
            source = ""
    if not source.endswith("(sweep simulate)"):
        raise ConfigError(
            f"-o {str(out)!r} is an existing folder that is not a `sweep simulate` output; "
            "give another path (OUT.nc or OUT.zarr) or remove it"
        )


def write_dataset(ds: xr.Dataset, out: Path) -> None:
    """Write ``ds`` to ``out`` (zarr v3 if it ends in .zarr, else netCDF via scipy), through a
    temporary sibling so that a failed write leaves no partial file behind."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    try:
        if out.suffix == ".zarr":
            with warnings.catch_warnings():  # zarr v3 calls consolidated metadata experimental
                warnings.filterwarnings("ignore", message="Consolidated metadata")
                ds.to_zarr(tmp, mode="w", zarr_format=3)
        else:
            ds.to_netcdf(tmp, engine="scipy")
        _remove(out)
        os.replace(tmp, out)
    finally:
        _remove(tmp)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _fmt(v) -> str:
    v = np.asarray(v).item()
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return "NaN" if not math.isfinite(v) else f"{v:.6g}"


def metrics_table(ds: xr.Dataset) -> str:
    """The scalar metrics of a trajectory as a small aligned text table."""
    rows = [("metric", "value", "units", "meaning")]
    for k in K.METRIC_NAMES:
        v = ds[k]
        value = _fmt(v.values)
        if k == "status":
            value = f"{value} ({K.STATUS_MEANINGS[K.Status(int(v))]})"
        units = "" if v.attrs["units"] == "1" else v.attrs["units"]
        rows.append((k, value, units, v.attrs["long_name"]))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"  {a:<{w[0]}}  {b:>{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows)


def cli_simulate(args) -> int:
    """sweep simulate CONFIG [-o OUT] [--png FIG] [--set KEY=VALUE ...]"""
    cfg = load_config(args.config, args.overrides)
    check_simulate(cfg)
    stem = Path(args.config).stem
    out = Path(args.out) if args.out else Path("outputs") / f"{stem}.traj.nc"
    png = Path(args.png) if args.png else Path("outputs") / f"{stem}.traj.png"
    _check_png(png)
    _check_out(out)
    from .plots import time_history_figure  # matplotlib only once the input is known good

    ds = simulate(cfg, name=stem)
    fig = time_history_figure(ds)  # before writing anything: a figure error leaves no files
    write_dataset(ds, out)
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(f".{png.stem}.tmp-{os.getpid()}{png.suffix}")
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, png)
    finally:
        _remove(tmp)
    print(ds.attrs["title"])
    print(metrics_table(ds))
    print(f"wrote {out}")
    print(f"wrote {png}")
    sys.stdout.flush()
    return 0
