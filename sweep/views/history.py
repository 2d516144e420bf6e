"""The time history of one trajectory (`sweep simulate --png`): currents, torques, angles,
E, P, Q, the configuration plane and P against Q, with the verdict's times marked."""

from __future__ import annotations

import math

import numpy as np
import xarray as xr
from matplotlib.figure import Figure

from .labels import point_texts, with_units


def _legend(ax) -> None:
    """A legend to the right of the panel, clear of the curves."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize="small", frameon=False)


def magnetic_torques(ds: xr.Dataset) -> tuple[np.ndarray, np.ndarray]:
    """magnetic_torques(ds) -> (tau1, tau2): the coil torques i_j M_mag(phi_j) of (1), (3)
    along a trajectory dataset, N m (positive current repels)."""
    import tomllib

    import kernels as K

    from ..config import config_from_dict

    cfg = config_from_dict(tomllib.loads(ds.attrs["config"]))
    rig = K.PRESETS[cfg.model.magnets]
    over = {k: v for k, v in cfg.model.params.model_dump().items() if v is not None}
    rig = rig._replace(**over)
    a, b = float(rig.a), float(rig.b)

    def torque(phi, i):
        phi = np.asarray(phi, np.float64)
        return np.asarray(i, np.float64) * (2.0 * a / b) * np.exp(-(phi * phi) / b) * phi

    return torque(ds["phi1"].values, ds["i1"].values), torque(ds["phi2"].values, ds["i2"].values)


def until_stop(ds: xr.Dataset) -> xr.Dataset:
    """The trajectory up to its t_stop: every time series NaN after it (a sweep decides the
    verdict there and integrates no further; what follows, a state past the model's validity
    included, is no part of the result)."""
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    t = ds["t"]
    if not math.isfinite(t_stop) or t_stop >= float(t[-1]):
        return ds
    tol = 1e-9 * max(1.0, t_stop)
    out = ds.copy()
    for k, v in ds.data_vars.items():
        if "t" in v.dims:
            out[k] = v.where(t <= t_stop + tol)
    return out


def _mark_times(axs, ds: xr.Dataset, t: np.ndarray) -> None:
    t_reach = float(ds["t_reach"]) if "t_reach" in ds else math.nan
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    for a in axs:
        if math.isfinite(t_reach):
            a.axvline(t_reach, color="tab:red", lw=0.8, ls="--")
        if math.isfinite(t_stop) and t_stop < t[-1]:
            a.axvline(t_stop, color="0.4", lw=0.8, ls="-.")
        a.grid(alpha=0.3)


def _verdict(ds: xr.Dataset, t: np.ndarray) -> str:
    t_reach = float(ds["t_reach"]) if "t_reach" in ds else math.nan
    t_stop = float(ds["t_stop"]) if "t_stop" in ds else math.nan
    success = bool(ds.get("success", False))
    verdict = "success" if success else "no success"
    mark = f"t_reach = {t_reach:.4g} s (red)" if math.isfinite(t_reach) else "not reached"
    if math.isfinite(t_stop) and t_stop < t[-1]:
        status = int(ds.get("status", 0))
        if status:
            why = ds["status"].attrs.get("flag_meanings", "").split()[status].replace("_", " ")
        elif math.isfinite(t_reach) and not success:
            why = "hold lost"
        else:
            why = "energy floor"
        mark += f", stopped at t_stop = {t_stop:.4g} s (grey): {why}"
    return f"{verdict}: {mark}"


def _model_name(form: str) -> str:
    """How a legend names a model form: "<kind> model", and the form where its kind has
    several and it is not the first (the default)."""
    import kernels as K

    record = K.MODELS.get(form)
    if record is None:
        return form
    forms = K.forms_of(record.kind)
    return f"{record.kind} model" + ("" if form == forms[0] else f" ({form})")


def time_history_figure(ds: xr.Dataset, compare: xr.Dataset | None = None) -> Figure:
    """time_history_figure(ds, compare=None) -> Figure in the spirit of the paper's Fig. 5.

    Parameters
    ----------
    ds : xarray.Dataset
        A trajectory dataset of ``sweep.views.simulate.simulate``.
    compare : xarray.Dataset, optional
        A second trajectory of the same case (the other model: the averaged one beside the
        full one), overlaid dashed on the slow quantities (currents, E, P, Q and P against Q).
        The fast quantities (torques, angles, configuration plane) are the first dataset's.

    Returns
    -------
    matplotlib.figure.Figure
        Left, against time: (a) coil currents, (b) magnetic torques i_j M_mag(phi_j) (N m),
        (c) angles, (d) E, (e) P, (f) Q; right: (g) the configuration plane (phi1, phi2)
        and (h) P against Q. The localization time t_reach and the stop time are marked,
        and the s_reach level of the target on P.
    """
    t = ds["t"].values
    ds = until_stop(ds)
    compare = until_stop(compare) if compare is not None else None
    own = _model_name(str(ds.attrs.get("model")))
    other = _model_name(str(compare.attrs.get("model"))) if compare is not None else ""
    fig = Figure(figsize=(12.5, 12.0), layout="constrained")
    gs = fig.add_gridspec(6, 2, width_ratios=(2.3, 1.0))
    left = [fig.add_subplot(gs[0, 0])]
    left += [fig.add_subplot(gs[k, 0], sharex=left[0]) for k in range(1, 6)]
    plane = fig.add_subplot(gs[0:3, 1])
    pq = fig.add_subplot(gs[3:6, 1])
    ax_i, ax_tau, ax_phi, ax_E, ax_P, ax_Q = left

    def overlay(ax, key, label, **kw):
        if compare is not None and key in compare:
            ax.plot(compare["t"].values, compare[key].values, ls="--", lw=1.2, label=label, **kw)

    ax_i.plot(t, ds["i1"].values, label="i1 (coil 1)", color="tab:blue")
    ax_i.plot(t, ds["i2"].values, label="i2 (coil 2)", color="tab:orange")
    overlay(ax_i, "i1", f"i1, {other}", color="navy")
    overlay(ax_i, "i2", f"i2, {other}", color="saddlebrown")
    ax_i.set_ylabel(with_units("(a) current", "A"))
    _legend(ax_i)

    has_angles = all(k in ds for k in ("phi1", "phi2"))
    if has_angles:
        tau1, tau2 = magnetic_torques(ds)
        ax_tau.plot(t, tau1, lw=0.6, label="coil 1 on pendulum 1", color="tab:blue")
        ax_tau.plot(t, tau2, lw=0.6, label="coil 2 on pendulum 2", color="tab:orange", alpha=0.8)
        ax_phi.plot(t, ds["phi1"].values, lw=0.6, label="phi1", color="tab:blue")
        ax_phi.plot(t, ds["phi2"].values, lw=0.6, label="phi2", color="tab:orange", alpha=0.8)
        _legend(ax_tau)
        _legend(ax_phi)
        plane.plot(ds["phi1"].values, ds["phi2"].values, lw=0.4, color="tab:purple")
        lim = 1.05 * float(np.nanmax(np.abs([ds["phi1"].values, ds["phi2"].values])))
        plane.set_xlim(-lim, lim)
        plane.set_ylim(-lim, lim)
    ax_tau.set_ylabel(with_units("(b) magnetic torque", "N m"))
    ax_phi.set_ylabel(with_units("(c) angle", "rad"))
    plane.set_aspect("equal")
    plane.set_xlabel(with_units("phi1", "rad"))
    plane.set_ylabel(with_units("phi2", "rad"))
    plane.set_title("(g) configuration plane", fontsize="medium")
    plane.grid(alpha=0.3)

    ax_E.plot(t, ds["E"].values, color="k", label=own)
    overlay(ax_E, "E", other, color="tab:purple")  # red dashed is the t_reach marker
    ax_E.set_ylabel(with_units("(d) E", "rad2 s-2"))
    ax_E.set_ylim(bottom=0)
    _legend(ax_E)

    ax_P.plot(t, ds["P"].values, color="tab:green", label=f"P, {own}")
    overlay(ax_P, "P", f"P, {other}", color="darkgreen")
    s_reach = float(ds.attrs.get("s_reach", 0.9))
    target = int(ds.attrs.get("target", 2))
    level = -s_reach if target == 2 else s_reach
    ax_P.axhline(level, color="0.5", ls=":", lw=1, label=f"P = {level:g}\n(s_reach level)")
    ax_P.set_ylim(-1.05, 1.05)
    ax_P.set_ylabel("(e) P, energy\ndistribution")
    _legend(ax_P)

    ax_Q.plot(t, ds["Q"].values, color="tab:brown", lw=0.8, label=f"Q, {own}")
    overlay(ax_Q, "Q", f"Q, {other}", color="k")
    ax_Q.set_ylim(-1.05, 1.05)
    ax_Q.set_ylabel("(f) Q = cos(Delta),\ncoherency")
    ax_Q.set_xlabel(with_units("t", "s"))
    _legend(ax_Q)
    for a in left[:-1]:
        a.tick_params(labelbottom=False)

    pq.plot(ds["Q"].values, ds["P"].values, lw=0.6, color="tab:green", label=own)
    if compare is not None:
        pq.plot(compare["Q"].values, compare["P"].values, ls="--", lw=1.0, color="k", label=other)
    pq.plot(ds["Q"].values[:1], ds["P"].values[:1], "o", color="k", ms=5, label="start")
    pq.set_xlim(-1.05, 1.05)
    pq.set_ylim(-1.05, 1.05)
    pq.set_xlabel("Q = cos(Delta)")
    pq.set_ylabel("P")
    pq.set_aspect("equal")
    pq.set_title("(h) P against Q", fontsize="medium")
    pq.legend(fontsize="small", loc="best")
    pq.grid(alpha=0.3)

    _mark_times(left, ds, t)
    left[0].set_xlim(t[0], t[-1])
    state, gains = point_texts(ds.attrs)
    head = str(ds.attrs.get("title", "trajectory")).split("; ", 1)[0]
    if state:
        head += f"\n{state}; {gains}"
    head += f"\n{own}, {_verdict(ds, t)}"
    if compare is not None:
        head += f"\ndashed: {other}, {_verdict(compare, compare['t'].values)}"
    fig.suptitle(head, fontsize="medium")
    return fig
