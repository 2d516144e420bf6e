"""`sweep simulate`: one trajectory of the configured model, its metrics and a time-history figure.

``simulate(cfg)`` returns the trajectory as an xarray Dataset (SPEC section 6, "Trajectory output
of simulate"): dimension ``t`` (s); ``phi1, v1, phi2, v2`` (rad, rad/s); ``E`` (trace of the
energy matrix (9), rad^2/s^2), ``P``, ``Q`` (13), ``Delta`` (rad); the coil currents ``i1, i2``
(A) of the control law on the saved states (``kernels.trajectory_series``); and every metric
record as a scalar variable, computed by ``kernels.integrate_metrics`` on the same initial
state (a batch of one), so they are exactly what a sweep would store for this point (read as
xarray reads the store: a declared fill value is NaN). The `sweep simulate` command
(``sweep.commands.simulate``) validates everything first, then writes the dataset
(``write_dataset``: netCDF, or zarr v3 when the path ends in ``.zarr``) and the PNG.
"""

from __future__ import annotations

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import xarray as xr

import kernels as K

from ..config import COMPARED_KINDS, Config, ConfigError, describe_studies
from ..engine.batch import Problem, gains, rig_params, thresholds
from ..engine.lanes import realism_inputs
from ..store import CONVENTIONS, atomic_write, software_version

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


def save_dt_of(cfg: Config) -> float:
    """save_dt_of(cfg) -> the saving interval, s.

    simulate.save_dt as given; left at its default (0.01 s) it becomes the model's step where
    the model steps more coarsely (the averaged model's integrator.averaged_dt), so that
    `--set model.kind='averaged'` just works.
    """
    s = cfg.simulate
    if "save_dt" not in s.model_fields_set and not _whole(s.save_dt, cfg.model_dt):
        return max(s.save_dt, cfg.model_dt)
    return s.save_dt


def other_model_overrides(cfg: Config) -> list[str]:
    """other_model_overrides(cfg) -> the --set items that turn the case into the other model
    (averaged for a full-model config, full for an averaged one), for `simulate --compare`.

    The averaged model's step becomes t_end / ceil(t_end / averaged_dt), the largest step
    not above integrator.averaged_dt that divides t_end, and the saves follow it when the
    config's save_dt is not a whole number of it.
    """
    other = next(k for k in COMPARED_KINDS if k != cfg.model.kind)
    key = K.MODELS[K.forms_of(other)[0]].step
    if key == "dt":
        return [f"model.kind={other!r}"]
    t_end = cfg.integrator.t_end
    step = t_end / math.ceil(t_end / getattr(cfg.integrator, key) - 1e-9)
    out = [f"model.kind={other!r}", f"integrator.{key}={step!r}"]
    if not (_whole(cfg.simulate.save_dt, step) and _whole(t_end, cfg.simulate.save_dt)):
        out.append(f"simulate.save_dt={step!r}")
    return out


def check_simulate(cfg: Config) -> None:
    """check_simulate(cfg) -> None if the [simulate] case can run.

    Raises
    ------
    ConfigError
        save_dt not a whole number of the model's steps (integrator.dt, or
        integrator.averaged_dt for the averaged model) or not dividing t_end, or an initial
        state without energy.
    """
    t_end, save_dt = cfg.integrator.t_end, save_dt_of(cfg)
    step, dt = cfg.model_dt_key, cfg.model_dt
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
    """initial_state(cfg, prob, params) -> the initial state, shape (n_state,), of
    ``prob.dtype``.

    From [simulate] E0, P0, Delta0 (``Model.from_epd``: the inverse map (15) at delta = 0), or
    from phi1, v1, phi2, v2 (``Model.from_angles``: e.g. envelopes at t = 0 for the averaged
    model).
    """
    s = cfg.simulate
    dtype = prob.dtype
    if s.uses_angles:
        y0 = prob.model.from_angles(jnp.asarray([s.phi1, s.v1, s.phi2, s.v2], dtype), params)
    else:
        E0, P0, D0 = (jnp.asarray(v, dtype) for v in (s.E0, s.P0, s.Delta0))
        y0 = prob.model.from_epd(E0, P0, D0, params)
    return jnp.asarray(y0, dtype)


def _setup(cfg: Config):
    check_simulate(cfg)
    prob = Problem.from_config(cfg)
    K.check_dtype(prob.dtype)
    rig = rig_params(cfg)
    params = K.model_params(rig, cfg.model.friction_eps)
    params = jax.tree_util.tree_map(lambda v: jnp.asarray(v, prob.dtype), params)
    g = gains(cfg, law=prob.controller.law)
    realism = None
    if cfg.realism is not None:  # one lane: sample 0 of grid index 0 keys the noise
        key = np.zeros(1, np.uint32)
        realism, i_max = realism_inputs(cfg, {}, key, key, rig)
        if i_max is not None:
            g[K.I_MAX] = i_max
    return prob, params, g, initial_state(cfg, prob, params), realism


def _metrics(cfg: Config, prob: Problem, params, g, y0, realism) -> dict[str, np.ndarray]:
    s = cfg.simulate  # the tie rule at t = 0 reads the exact P0 of an (E0, P0, Delta0) start
    s0 = None if s.uses_angles else np.array([prob.controller.sign * s.P0])
    return K.integrate_metrics(
        prob.spec,
        y0[:, None],
        K.Inputs(params, g, thresholds(cfg), s0=s0),
        schedule=K.Schedule(early_exit=cfg.integrator.early_exit),
        loop=K.Loop(realism=realism),
    )


def simulate_metrics(cfg: Config) -> dict[str, np.ndarray]:
    """simulate_metrics(cfg) -> the metrics of the [simulate] trajectory (no time series: the
    cheap path of ``simulate``).

    Returns
    -------
    dict of str to numpy.ndarray
        One 0-d array per metric record, as ``kernels.integrate_metrics`` returns them (a
        fill value as it is, not decoded).

    Raises
    ------
    ConfigError
        A case that cannot run (``check_simulate``).
    """
    return {k: v[0] for k, v in _metrics(cfg, *_setup(cfg)).items()}


def simulate(
    cfg: Config, name: str = "simulate", invocation: str = "", extra_attrs: dict | None = None
) -> xr.Dataset:
    """simulate(cfg, name="simulate", invocation="", extra_attrs=None) -> the [simulate]
    trajectory and its metrics.

    Parameters
    ----------
    cfg : Config
    name : str
        E.g. the config stem, for the title.
    invocation : str
        The command line, for the provenance attributes (default `sweep simulate NAME`).
    extra_attrs : dict, optional
        More global attributes (e.g. the store and index of a sweep point).

    Returns
    -------
    xarray.Dataset
        Dimension ``t`` (s, every save_dt); phi1, v1, phi2, v2, E, P, Q, Delta, i1, i2 (see
        the module docstring); every metric record as a 0-d variable with its CF attributes
        (float64 NaN where a declared fill value, as the store reads). The title states
        the initial state and the gains; they are also attributes (``initial_E0``, ...,
        ``gain_i0``, ..., ``rig_ke`` for a [model.params] value), with the provenance of
        ``sweep.store.provenance.attributes``.

    Raises
    ------
    ConfigError
        A case that cannot run (``check_simulate``).
    kernels.PrecisionError
        float64 while JAX float64 is off.
    """
    prob, params, g, y0, realism = _setup(cfg)
    spec, inputs = prob.spec, K.Inputs(params, g)
    save = K.SaveAt(dt=save_dt_of(cfg))  # with [realism]: the currents the plant carried
    traj = K.integrate_trajectory(spec, y0, inputs, save=save, loop=K.Loop(realism=realism))
    t = traj.t
    metrics = _metrics(cfg, prob, params, g, y0, realism)
    series = K.trajectory_series(spec, traj, inputs)

    data_vars = {}
    for k, v in series.items():
        units, long_name = _SERIES_ATTRS[k]
        attrs = {"units": units, "long_name": long_name}
        if k in K.ANGLES and prob.model.reconstructs_angles:
            attrs["comment"] = f"reconstructed from the {prob.model.name} state"
        data_vars[k] = xr.Variable(("t",), np.asarray(v, np.float64), attrs)
    for m in prob.metrics:
        attrs = m.attrs
        if m.flags:
            attrs["flag_values"] = np.asarray(attrs["flag_values"], m.dtype)
        # as xarray reads the store's variable: a declared fill value is missing (NaN)
        value = m.decoded(np.asarray(metrics[m.name][0]).astype(m.dtype))
        data_vars[m.name] = xr.Variable((), value, attrs)

    from ..store import attributes
    from .labels import point_texts

    c = cfg.control
    options = c.options_for(prob.controller.law)
    law = c.law + "".join(f" ({k} {v})" for k, v in options.items())
    s = cfg.simulate
    state_keys = ("phi1", "v1", "phi2", "v2") if s.uses_angles else ("E0", "P0", "Delta0")
    point: dict[str, float] = {f"initial_{k}": float(getattr(s, k)) for k in state_keys}
    point |= {f"gain_{k}": float(v) for k, v in c.gains_for(prob.controller.law).items()}
    rig = {k: v for k, v in cfg.model.params.model_dump().items() if v is not None}
    point |= {f"rig_{k}": float(v) for k, v in rig.items()}
    state, gain_text = point_texts(point, tex=False)
    head = f"{name}: {prob.model.name} model, law {law}, target pendulum {c.target}"
    attrs = {
        "title": f"{head}; {state}; {gain_text}",
        "Conventions": CONVENTIONS,
        "source": f"magpend-sweep {software_version()} (sweep simulate)",
        "config": cfg.to_toml(),
        "config_sha256": cfg.fingerprint(),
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
        **describe_studies(cfg),
        **point,
        **attributes(invocation or f"sweep simulate {name}"),
        **(extra_attrs or {}),
    }
    if cfg.uncertainty is not None:
        attrs["uncertainty"] = (
            "not sampled by simulate: the nominal rig (" + attrs["uncertainty"] + ")"
        )
    coords = {"t": xr.Variable(("t",), t, {"units": "s", "long_name": "time"})}
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


# -- output ------------------------------------------------------------------------------------


def check_out(out: Path) -> None:
    """check_out(out) -> None if ``out`` may be written.

    Raises
    ------
    ConfigError
        ``out`` is a folder that is not an earlier `sweep simulate` output (a sweep store,
        say): a trajectory only ever replaces a trajectory.
    """
    import warnings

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
    """write_dataset(ds, out) -> None: zarr v3 if ``out`` ends in .zarr, else netCDF (scipy),
    through a temporary sibling so that a failed write leaves no partial file behind."""
    import warnings

    def write(tmp: Path) -> None:
        if out.suffix == ".zarr":
            with warnings.catch_warnings():  # zarr v3 calls consolidated metadata experimental
                warnings.filterwarnings("ignore", message="Consolidated metadata")
                ds.to_zarr(tmp, mode="w", zarr_format=3)
        else:
            ds.to_netcdf(tmp, engine="scipy")

    atomic_write(out, write)


def _fmt(v) -> str:
    v = np.asarray(v).item()
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    return "NaN" if not math.isfinite(v) else f"{v:.6g}"


def metrics_table(ds: xr.Dataset, metrics: tuple[K.Metric, ...] | None = None) -> str:
    """metrics_table(ds, metrics=None) -> the scalar metrics of a trajectory as an aligned
    text table: value (flags with their meaning), units, long_name; ``metrics`` (records)
    default to kernels.METRICS."""
    names = [m.name for m in (metrics or K.METRICS.values()) if m.name in ds]
    rows = [("metric", "value", "units", "meaning")]
    for k in names:
        v = ds[k]
        value = _fmt(v.values)
        meanings = str(v.attrs.get("flag_meanings", "")).split()
        flags = [int(f) for f in np.atleast_1d(v.attrs.get("flag_values", []))]
        x = float(v.values)
        if meanings and math.isfinite(x) and int(x) in flags:
            value = f"{int(x)} ({meanings[flags.index(int(x))]})"
        units = "" if v.attrs["units"] == "1" else v.attrs["units"]
        rows.append((k, value, units, v.attrs["long_name"]))
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"  {a:<{w[0]}}  {b:>{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows)
