"""The paper's simulated figures, one function each (Figs. 4, 5, 6, 7, 8, 10, 12, 13): every
statement of the paper beside the number this project computes, with the figure drawn."""

from __future__ import annotations

import math

import numpy as np
import xarray as xr

import kernels as K

from .labels import with_units
from .paper import Context, FigureReport, first_time, fmt, stop_text, until

#: the currents of this project's Fig. 6 panels (the paper gives none), A
FIG6_CURRENTS = {
    "(a) free: ": (0.0, 0.0),
    "(b) one repelling coil: ": (0.1, 0.0),
    "(c) stronger: ": (0.2, 0.0),
    "(g) both repelling: ": (0.1, 0.1),
    "(h) opposite signs: ": (0.1, -0.1),
    "(i) both attracting: ": (-0.1, -0.1),
}
FIG6_E = 20.0
FIG13_CASES = (
    ("antiphase", "fig13_antiphase"),
    ("rotating", "fig13_rotating"),
    ("rotating, i0 = 0.5 A", "fig13_rotating_i0_0.5"),
    ("inphase", "fig13_inphase"),
)


def fig4(ctx: Context) -> FigureReport:
    """Fig. 4: the type of the equilibrium over (i1, i2) from (5), large magnets."""
    from .figures import stability_figure

    rep = FigureReport(4, "Equilibrium type over the coil currents (eigenfrequencies (5))")
    p = ctx.params("fig05_open_loop")  # large magnets, as the caption says
    crit = {k: float(v) for k, v in K.critical_currents(p).items()}
    a = crit["asymptote"]
    i = np.linspace(-3.0 * a, 3.0 * a, 121)
    I1, I2 = np.meshgrid(i, i)
    kind = np.asarray(K.classify_equilibrium(p, I1, I2))
    w = np.stack([np.asarray(v) for v in K.eigenfrequencies_squared(p, I1, I2)], -1)
    h = np.asarray(K.hessian_eigenvalues(p, I1, I2))
    hess_kind = (h < 0).sum(-1)
    agree = float(np.mean(hess_kind == kind))
    rel = float(np.max(np.abs(w - h)) / np.max(np.abs(w)))
    neg = kind[(I1 <= 0) & (I2 <= 0)]
    rep.values.update(crit)
    rep.values.update(
        hessian_agreement=agree,
        hessian_max_rel_diff=rel,
        negative_all_minimum=bool(np.all(neg == K.MINIMUM)),
        kind_both_high=int(K.classify_equilibrium(p, 2 * a, 2 * a)),
        kind_one_high=int(K.classify_equilibrium(p, 2 * a, 0.0)),
        kind_other_high=int(K.classify_equilibrium(p, 0.0, 2 * a)),
    )
    rep.row(
        "Boundaries 'obtained by sequentially setting to zero the natural frequencies of "
        "linearized model given by Eq. (5)' (caption); (5) are the eigenvalues of the "
        "Hessian of (4)",
        "(5)",
        f"(5) and the Hessian of (4) by autodiff give the same type at {100 * agree:.1f} % of "
        f"{kind.size} current pairs (largest relative difference {rel:.1e})",
        agree == 1.0,
    )
    rep.row(
        "'negative currents preserve the minimum of potential energy' (Sec. 3.2)",
        "minimum for i1, i2 <= 0",
        f"minimum at all {neg.size} sampled pairs with i1, i2 <= 0",
        rep.values["negative_all_minimum"],
    )
    names = K.EQUILIBRIUM_NAMES
    one, other, both = (
        rep.values[k] for k in ("kind_one_high", "kind_other_high", "kind_both_high")
    )
    rep.row(
        "'increasing either one or both currents eventually transforms the level lines ... "
        "to a saddle, or ... from concave to convex' (maximum) (Sec. 3.2)",
        "one high: saddle; both high: maximum",
        f"i1 = {2 * a:.3f} A alone: {names[one]}; i2 alone: {names[other]}; both: {names[both]}",
        one == K.SADDLE and other == K.SADDLE and both == K.MAXIMUM,
    )
    rep.row(
        "'the square dark blue area ... refers to a minimum' (caption): where the minimum ends",
        "(no values given)",
        f"on the diagonal at i1 = i2 = Omega^2/(2k) = {crit['diagonal_saddle']:.4f} A (saddle "
        f"above), maximum from {crit['diagonal_maximum']:.4f} A; one coil alone: "
        f"{crit['one_coil']:.4f} A; edges approach {a:.4f} A (a nearly square corner)",
        None,
    )
    rep.pngs.append(ctx.save(stability_figure(p, magnets="large"), "fig04.png"))
    return rep


def fig5(ctx: Context) -> FigureReport:
    """Fig. 5: open-loop currents (19), large magnets, full model vs averaged, free system."""
    from .history import time_history_figure

    rep = FigureReport(5, "Open-loop currents (19) on both coils, large magnets")
    full = ctx.run("fig05_open_loop")
    avg = ctx.run("fig05_open_loop", averaged=True)
    free = ctx.run("fig05_free")
    t, P, Q = full.t.values, full.P.values, full.Q.values
    t_reach = float(full.t_reach)
    t99 = first_time(t, P <= -0.99)
    q_max = float(np.max(Q[t <= t_reach])) if math.isfinite(t_reach) else math.nan
    t_avg = float(avg.t_reach)
    p_avg = np.interp(t, avg.t.values, avg.P.values)
    upto = t <= (t_reach if math.isfinite(t_reach) else t[-1])
    dP = float(np.max(np.abs(P - p_avg)[upto]))
    f_stop = float(free.t_stop)
    fE = free.E.values
    low = np.flatnonzero(fE < 0.1 * fE[0])
    t_low = float(free.t.values[low[0]]) if low.size else float(free.t.values[-1])
    fP = until(free, t_low).P.values
    late = until(free, f_stop).P.values
    rep.values.update(
        t_reach=t_reach,
        t_p99=t99,
        E_reach=float(full.E_reach),
        success=bool(full.success),
        q_max_before_reach=q_max,
        t_reach_averaged=t_avg,
        max_dP_averaged=dP,
        free_t_reach=float(free.t_reach),
        free_t_10pc=t_low,
        free_P_min=float(fP.min()),
        free_P_max=float(fP.max()),
        free_P_min_to_floor=float(late.min()),
        horizon=float(t[-1]),
    )
    rep.row(
        "'At about t = 12 sec, the energy distribution takes the lower boundary value P = -1, "
        "as the second pendulum absorbed all the energy' (Sec. 4.4)",
        "about 12 s",
        f"P <= -0.9 first at t_reach = {t_reach:.3f} s, P <= -0.99 at {fmt(t99)} s; "
        f"{100 * float(full.E_reach):.1f} % of the excitation left then",
        math.isfinite(t_reach) and abs(t_reach - 12.0) <= 0.5 and abs(t99 - 12.0) <= 1.0,
    )
    rep.row(
        "'during the entire process, the coherency index remains negative, Q = cos Delta < 0' "
        "(Sec. 4.4)",
        "Q < 0",
        f"largest Q up to t_reach: {q_max:.3f}",
        q_max < 0.0,
    )
    rep.row(
        "'a reasonable agreement between the outputs from the original and averaged "
        "equations' (Sec. 4.4)",
        "(shown, no number)",
        f"averaged model t_reach = {t_avg:.3f} s ({t_avg - t_reach:+.3f} s); largest |P_full - "
        f"P_averaged| up to t_reach = {dP:.3f}",
        abs(t_avg - t_reach) < 0.5 and dP < 0.1,
    )
    rep.row(
        "Free vibration: 'the total energy is gradually dissipating while its very small "
        "portion keeps moving from one pendulum to another' (Sec. 4.4); criterion: |P| < 0.1 "
        "while E >= 10 % of E(0) (sticking at low excitation, Sec. 3.1, is not averaged)",
        "P stays near 0",
        f"free system (i1 = i2 = 0): P in [{fP.min():.3f}, {fP.max():.3f}] "
        + (
            f"until E falls to 10 % at {t_low:.2f} s; later, at low excitation, P reaches "
            f"{late.min():.3f} before {stop_text(free)}"
            if low.size
            else f"up to the horizon {t_low:g} s (E still above 10 %)"
        )
        + "; never P <= -0.9",
        bool(np.all(np.abs(fP) < 0.1)) and not math.isfinite(float(free.t_reach)),
    )
    rep.pngs.append(ctx.save(time_history_figure(full, compare=avg), "fig05.png"))
    return rep


def _near(points, Delta: float, P: float):
    return min(
        points,
        key=lambda q: math.hypot(
            abs((q.Delta - Delta + math.pi) % (2 * math.pi) - math.pi), q.P - P
        ),
    )


def _reach_share(p, E, i1, i2, t_end: float) -> float:
    D = np.linspace(-math.pi, math.pi, 72, endpoint=False)
    r = K.frozen_flow((D, np.zeros_like(D)), E, p, (i1, i2), t_end=t_end)
    return float(np.mean((r["P_min"] <= -0.9) | (r["P_max"] >= 0.9)))


def fig6(ctx: Context) -> FigureReport:
    """Fig. 6: cross-sections of (17) at frozen E = 20 and constant currents."""
    from .figures import Portrait, portraits_figure

    rep = FigureReport(6, "Phase portraits of (17) in the (Delta, P) plane at frozen E = 20")
    p = ctx.params("fig05_open_loop")  # large magnets
    ps = ctx.params("fig13_antiphase")  # small magnets
    rep.notes.append(
        "The paper names neither the magnets nor the currents of Fig. 6. This project uses "
        "the large magnets (Figs. 4-5 of the same section) and the currents in the panel "
        "titles, and reports the currents where the topology changes instead of matching "
        "pictures."
    )
    free = K.stationary_points(FIG6_E, p, 0.0, 0.0)
    cons = K.stationary_points(FIG6_E, K.conservative(p), 0.0, 0.0)
    inph, anti = _near(free, 0.0, 0.0), _near(free, math.pi, 0.0)
    rep.values.update(
        free_count=len(free),
        free_inphase=f"({inph.Delta:.4f}, {inph.P:.4f}) {inph.label}",
        free_antiphase=f"({anti.Delta:.4f}, {anti.P:.4f}) {anti.label}",
        conservative_labels=",".join(q.label for q in cons),
    )
    rep.row(
        "(a) free system: stationary points (Delta, P) = (0, 0) inphase and (+-pi, 0) "
        "antiphase (Sec. 4.5)",
        "2 points",
        f"{len(free)} points: inphase ({inph.Delta:.4f}, {inph.P:.4f}), antiphase "
        f"({anti.Delta:.4f}, {anti.P:.4f}) (displaced by the unequal friction); without "
        f"dissipation both are {', '.join(sorted({q.label for q in cons}))}s",
        len(free) == 2 and abs(inph.P) < 0.01 and abs(anti.P) < 0.01,
    )
    energies = np.geomspace(2.0, 200.0, 13)
    anti_labels = [_near(K.stationary_points(E, p, 0.0, 0.0), math.pi, 0.0).label for E in energies]
    rep.values["antiphase_always_unstable"] = all(lab == "unstable focus" for lab in anti_labels)
    rep.row(
        "'the antiphase modes are always unstable spirals' (Sec. 4.5)",
        "unstable spiral",
        f"unstable focus at all {energies.size} sampled E in [2, 200] rad^2/s^2",
        rep.values["antiphase_always_unstable"],
    )
    e_switch = K.stability_change_energy(p, 0.0, 0.0, (0.0, 0.0), (20.0, 46.5))
    e_split = K.count_change_energy(p, 0.0, 0.0, (46.5, 80.0))
    e_21 = float(K.inphase_damping_threshold(p)) ** 2
    e_split_small = K.count_change_energy(ps, 0.0, 0.0, (20.0, 80.0))
    small_below = _near(K.stationary_points(0.98 * e_split_small, ps, 0.0, 0.0), 0.0, 0.0).label
    rep.values.update(
        inphase_switch_E=e_switch,
        inphase_split_E=e_split,
        threshold_21_E=e_21,
        small_inphase_split_E=e_split_small,
        small_inphase_below_split=small_below,
    )
    rep.row(
        "'the inphase mode is changing its type from stable to unstable spiral when the "
        "system total energy level drops' (Sec. 4.5)",
        "stable at high E, unstable at low E",
        f"large magnets: unstable focus below E = {e_switch:.2f}, stable focus above (the "
        f"damping of (21) changes sign at E = {e_21:.2f}, at exactly (0, 0)); but above "
        f"E = {e_split:.2f} the inphase point is a saddle between two stable local-mode foci "
        f"(the nonlinear-normal-mode bifurcation), so it is a stable spiral only in that "
        f"narrow window. Small magnets: split at E = {e_split_small:.2f}, below it "
        f"{small_below}: never stable",
        e_switch < e_split,
    )
    i_birth = K.count_change_current(FIG6_E, p, (1.0, 0.0), (0.0, 0.1))
    i_death = K.count_change_current(FIG6_E, p, (1.0, 0.0), (0.1, 0.2))
    at_b = K.stationary_points(FIG6_E, p, 0.1, 0.0)
    at_c = K.stationary_points(FIG6_E, p, 0.2, 0.0)
    run = K.frozen_flow((np.array([math.pi]), np.array([0.0])), FIG6_E, p, (0.2, 0.0), t_end=30.0)
    turns = float((run["Delta"][0] - math.pi) / (2 * math.pi))
    rep.values.update(
        saddle_birth_current=i_birth,
        annihilation_current=i_death,
        count_b=len(at_b),
        saddles_b=sum(q.kind == "saddle" for q in at_b),
        count_c=len(at_c),
        antiphase_turns_c=turns,
    )
    rep.row(
        "(b) a repelling current under one pendulum: 'generation of saddle points "
        "corresponding to local modes' (Fig. 6 caption)",
        "saddles appear",
        f"a saddle and a stable local-mode focus (P near -1) are born at i1 = {i_birth:.4f} A; "
        f"at i1 = 0.1 A: {len(at_b)} points, {rep.values['saddles_b']} saddle",
        rep.values["saddles_b"] >= 1,
    )
    rep.row(
        "(c) 'annihilation of the antiphase and local modes producing the running phase "
        "Delta' (Fig. 6 caption)",
        "antiphase point disappears, Delta runs",
        f"the antiphase focus and the saddle annihilate at i1 = {i_death:.4f} A; at i1 = 0.2 A "
        f"{len(at_c)} points remain and the flow from (pi, 0) turns Delta by {turns:.1f} "
        "revolutions in 30 s on its way to P = -1",
        len(at_c) < len(at_b) and abs(turns) >= 1.0,
    )
    shares = {}
    for amp in (0.05, 0.1):
        for key, (c1, c2) in {
            "free": (0, 0),
            "both_repelling": (amp, amp),
            "opposite": (amp, -amp),
            "both_attracting": (-amp, -amp),
        }.items():
            shares[f"{key}@{amp:g}"] = _reach_share(p, FIG6_E, c1, c2, 8.0)
    rep.values.update({f"reach_share_{k}": v for k, v in shares.items()})
    best = all(
        shares[f"opposite@{a:g}"]
        > max(shares[f"{k}@{a:g}"] for k in ("free", "both_repelling", "both_attracting"))
        for a in (0.05, 0.1)
    )
    text = "; ".join(
        f"|i| = {a:g} A: free {shares[f'free@{a:g}']:.2f}, both repelling "
        f"{shares[f'both_repelling@{a:g}']:.2f}, opposite {shares[f'opposite@{a:g}']:.2f}, both "
        f"attracting {shares[f'both_attracting@{a:g}']:.2f}"
        for a in (0.05, 0.1)
    )
    rep.row(
        "(g)-(i): 'the most effective transition to one of the local modes P ~ +-1 can be "
        "achieved with the currents of opposite signs' (Sec. 4.5)",
        "opposite signs best",
        "share of equipartition starts (P = 0, 72 phases) whose frozen-E flow reaches "
        f"|P| >= 0.9 within 8 s: {text}",
        best,
    )
    portraits = [
        Portrait.compute(FIG6_E, p, c1, c2, label=label)
        for label, (c1, c2) in FIG6_CURRENTS.items()
    ]
    title = (
        f"averaged model (17) at frozen E = {FIG6_E:g} rad$^2$ s$^{{-2}}$, large magnets, with "
        "dissipation (this project's choice of currents)"
    )
    rep.pngs.append(ctx.save(portraits_figure(portraits, title=title), "fig06.png"))
    return rep


def _open_loop(ctx: Context, number: int, title: str, currents: str, coils: str) -> FigureReport:
    from .figures import series_figure

    rep = FigureReport(number, title)
    name = f"fig{number:02d}"
    ctrl = ctx.run(f"{name}_open_loop")
    avg = ctx.run(f"{name}_open_loop", averaged=True)
    free = ctx.run(f"{name}_free")
    q0 = float(ctrl.Q.values[0])
    t_reach, t_avg = float(ctrl.t_reach), float(avg.t_reach)
    f_stop = float(free.t_stop)
    fP = until(free, f_stop).P.values
    rep.values.update(
        start_Q=q0,
        start_mode=K.mode_name(q0),
        t_reach=t_reach,
        success=bool(ctrl.success),
        t_stop=float(ctrl.t_stop),
        t_reach_averaged=t_avg,
        free_t_reach=float(free.t_reach),
        free_P_min=float(fP.min()),
        free_t_stop=f_stop,
        horizon=float(ctrl.t.values[-1]),
    )
    rep.row(
        "Released 'from different initial angular positions of a predominant antiphase mode "
        "with zero angular velocities' (Sec. 5)",
        "antiphase",
        f"Q(0) = {q0:.3f}: {K.mode_name(q0)}",
        K.mode_name(q0) == "antiphase",
    )
    rep.row(
        f"Currents {currents}: 'in the case of antiphase oscillation, the energy is moving from "
        "the oscillator, which is in the repelling magnetic field, to the oscillator "
        "subjected to the attracting field' (Sec. 8), here to pendulum 2 (P -> -1); "
        "criterion: P <= -0.9 reached, 'the energy has completely moved to the target "
        "oscillator for the first time' (Sec. 4.4)",
        "P -> -1 (plot, no number)",
        f"P <= -0.9 at t_reach = {fmt(t_reach)} s (averaged model {fmt(t_avg)} s); "
        + (
            "held to the end of the run"
            if bool(ctrl.success)
            else f"the hold (P <= -0.5) is lost at {float(ctrl.t_stop):.2f} s as the currents "
            "fall back towards A"
        ),
        math.isfinite(t_reach),
    )
    rep.row(
        "Free oscillations 'under zero input currents i1 = i2 = 0 for comparison' "
        f"(Fig. {number} (c), (f))",
        "no transfer",
        f"free system: P >= {fP.min():.3f} until {stop_text(free)}; never P <= -0.9",
        not math.isfinite(float(free.t_reach)),
    )
    runs = [
        ("currents (19), full model", ctrl, {"color": "tab:green"}),
        ("currents (19), averaged model", avg, {"color": "darkgreen", "ls": "--", "lw": 1.3}),
        ("free system, full model", free, {"color": "0.5", "lw": 0.8}),
    ]
    fig = series_figure(
        runs,
        quantities=("i1", "P", "Q"),
        title=f"Fig. {number}: {title} (simulations only)",
        labels={"i1": with_units(f"i1, coil 1 ({coils})", "A")},
    )
    rep.pngs.append(ctx.save(fig, f"{name}.png"))
    return rep


def fig7(ctx: Context) -> FigureReport:
    return _open_loop(
        ctx,
        7,
        "Open-loop current on coil 1 only, large magnets",
        "i1 = 0.001 + 0.08 sin^2(pi t/38.6) A, i2 = 0",
        "i2 = 0",
    )


def fig8(ctx: Context) -> FigureReport:
    rep = _open_loop(
        ctx,
        8,
        "Open-loop current on coil 1 only, faster, large magnets",
        "i1 = 0.001 + 0.1 sin^2(pi t/10.31) A, i2 = 0",
        "i2 = 0",
    )
    return rep


def fig10(ctx: Context) -> FigureReport:
    rep = _open_loop(
        ctx,
        10,
        "Open-loop currents of opposite signs, small magnets",
        "i1 = 0.001 + 0.4 sin^2(pi t/11.236) A, i2 = -i1",
        "i2 = -i1",
    )
    ctrl = ctx.run("fig10_open_loop")
    t = ctrl.t.values
    D = np.unwrap(ctrl.Delta.values)
    t_reach = float(ctrl.t_reach)
    before = ctrl.Q.values[t <= min(2.0, t_reach)]
    after = t >= t_reach
    turns = float(abs(D[after][-1] - D[after][0]) / (2 * math.pi)) if after.any() else math.nan
    rep.values.update(mean_Q_first_2s=float(before.mean()), turns_after_reach=turns)
    rep.row(
        "Fig. 11: 'the transition from energy equipartition (P ~ 0) to localization on "
        "pendulum 2 (P ~ -1) is accompanied by the transition from antiphase to running phase "
        "oscillations' (Sec. 5.2)",
        "antiphase, then running phase",
        f"mean Q over the first 2 s: {before.mean():.3f} (antiphase); from t_reach to "
        f"{t[-1]:.2f} s Delta turns {turns:.1f} times",
        float(before.mean()) < -0.5 and turns >= 1.0,
    )
    return rep


def fig12(ctx: Context) -> FigureReport:
    """Fig. 12: the linearizations (20)-(21) against the averaged model under Fig. 11a's
    currents, from E(0) = 30, P(0) = 0.02 near antiphase and near inphase."""
    from .figures import series_figure

    rep = FigureReport(12, "Linearized (20)-(21) against the averaged model, Fig. 11a currents")
    rep.notes.append(
        "The averaged curve is the project's averaged model in envelope coordinates (the "
        "same leading-order dynamics as the corrected (17), regular at P = +-1); (20)-(21) "
        "are integrated with E(t) taken from it, as the paper's 'E decays slowly' suggests, "
        "and dP/dt(0) from the second row of (17)."
    )
    p = ctx.params("fig10_open_loop")
    panels = []
    for mode, D0 in (("antiphase", math.pi - 0.001), ("inphase", -0.001)):
        start = {"E0": 30.0, "P0": 0.02, "Delta0": D0}
        avg = ctx.run("fig10_open_loop", averaged=True, simulate=start)
        full = ctx.run("fig10_open_loop", simulate=start)
        t = avg.t.values
        dP0 = float(
            K.epd_rhs(0.0, np.array([30.0, 0.02, D0]), p, float(avg.i1[0]), float(avg.i2[0]))[1]
        )
        lin = np.asarray(
            K.linearized_trajectory(
                t, avg.E.values, (avg.i1.values, avg.i2.values), p, mode, (0.02, dP0)
            )
        )
        Pa = avg.P.values
        dev = np.abs(lin - Pa)
        bad = np.flatnonzero(dev > 0.1)
        upto = float(np.max(np.abs(Pa[: bad[0]]))) if bad.size else float(np.max(np.abs(Pa)))
        small = np.flatnonzero(np.abs(Pa) > 0.5)
        dev_small = float(dev[: small[0]].max()) if small.size else float(dev.max())
        rep.values.update(
            {
                f"{mode}_agree_upto_absP": upto,
                f"{mode}_max_dev_absP_below_0.5": dev_small,
                f"{mode}_P_end_averaged": float(Pa[-1]),
            }
        )
        rep.row(
            f"{mode} start: 'the linearized version remains reasonably applicable even in a "
            "wider interval of the energy distribution P' (Sec. 6.2)",
            "applicable beyond |P| << 1",
            f"(20)/(21) within 0.1 of the averaged P until |P| = {upto:.2f}; largest "
            f"difference while |P| <= 0.5: {dev_small:.3f}",
            upto >= 0.5,
        )
        ds = xr.Dataset({"P": ("t", lin)}, coords={"t": t})
        panels.append((mode, full, avg, ds))
    runs = []
    colours = {"antiphase": "tab:blue", "inphase": "tab:red"}
    for mode, full, avg, lin in panels:
        c = colours[mode]
        runs += [
            (f"{mode}: full model (6)-(7)", full, {"color": c, "lw": 0.5, "alpha": 0.5}),
            (f"{mode}: averaged model", avg, {"color": c, "lw": 1.4}),
            (
                f"{mode}: linearized ({20 if mode == 'antiphase' else 21})",
                lin,
                {"color": "k", "ls": "--", "lw": 1.1},
            ),
        ]
    fig = series_figure(
        runs,
        quantities=("i1", "P"),
        level=None,
        title="Fig. 12: linearizations (20)-(21) against the averaged model",
    )
    rep.pngs.append(ctx.save(fig, "fig12.png"))
    return rep


def fig13(ctx: Context) -> FigureReport:
    """Fig. 13: feedback (22) from antiphase, rotating and inphase starts, small magnets."""
    from .figures import fig13_figure

    rep = FigureReport(13, "Feedback (22) from antiphase, rotating and inphase starts")
    panels = []
    all_ok = True
    for label, name in FIG13_CASES:
        full = ctx.run(name)
        avg = ctx.run(name, averaged=True)
        t = full.t.values
        t_reach = float(full.t_reach)
        q0 = float(full.Q.values[0])
        during = full.Q.values[t <= t_reach] if math.isfinite(t_reach) else full.Q.values
        key = name.removeprefix("fig13_")
        rep.values.update(
            {
                f"{key}_t_reach": t_reach,
                f"{key}_E_reach": float(full.E_reach),
                f"{key}_success": bool(full.success),
                f"{key}_start_mode": K.mode_name(q0),
                f"{key}_transfer_mode": K.mode_name(float(np.median(during))),
                f"{key}_t_reach_averaged": float(avg.t_reach),
            }
        )
        all_ok &= bool(full.success)
        rep.row(
            f"{label} start (E = 30, P = 0.02, Appendix A): 'the energy is transferred from "
            "the first to the second pendulum, P ~ -1' (Sec. 7)",
            "P -> -1",
            f"starts {K.mode_name(q0)} (Q(0) = {q0:.3f}), localizes from the "
            f"{rep.values[f'{key}_transfer_mode']} mode (median Q before) at t_reach = "
            f"{t_reach:.3f} s (averaged model {float(avg.t_reach):.3f} s), held: "
            f"{bool(full.success)}",
            bool(full.success) and abs(float(avg.t_reach) - t_reach) < 0.5,
        )
        panels.append((label, full, avg))
    rep.values["all_localize"] = all_ok
    horizon = float(ctx.run("fig13_rotating").t.values[-1])
    lo, hi = 6.0, min(14.0, horizon)
    if hi > lo + 0.5:
        top = {
            name: float(np.max(ctx.run(name).P.sel(t=slice(lo, hi)).values))
            for name in ("fig13_rotating", "fig13_rotating_i0_0.5")
        }
        rep.values.update(
            rotating_P_max=top["fig13_rotating"], rotating_05_P_max=top["fig13_rotating_i0_0.5"]
        )
        rep.row(
            "'there is some fluctuation in the case of the initial rotating phase (d), it can be "
            "reduced by increasing the currents amplitude i0' (Sec. 7)",
            "i0 = 0.5 A fluctuates less",
            f"largest P over {lo:g}-{hi:g} s: {top['fig13_rotating']:.4f} at i0 = 0.35 A, "
            f"{top['fig13_rotating_i0_0.5']:.4f} at i0 = 0.5 A",
            top["fig13_rotating_i0_0.5"] < top["fig13_rotating"],
        )
    else:
        rep.notes.append(f"horizon {horizon:g} s: too short for the fluctuation window 6-14 s")
    kept = {}
    for label, D0 in (
        ("antiphase", math.pi - 0.001),
        ("rotating", math.pi / 2 - 0.001),
        ("inphase", -0.001),
    ):
        ds = ctx.run("fig13_antiphase", simulate={"E0": 30.0, "P0": -0.95, "Delta0": D0})
        t, P, E = ds.t.values, ds.P.values, ds.E.values
        above = np.flatnonzero(E < ds.attrs["e_floor"] * E[0])
        n = above[0] if above.size else t.size
        k = int(np.argmax(P[:n]))
        back = np.flatnonzero(P[k:n] <= -0.9)
        kept[label] = (float(P[k]), float(t[k]), float(t[k + back[0]]) if back.size else math.nan)
    rep.values.update({f"stays_{k}_P_max": v[0] for k, v in kept.items()})
    rep.row(
        "'the energy remains with the second pendulum whenever it is initially there' "
        "(Sec. 7); criterion: from P(0) = -0.95 (E = 30, i0 = 0.35 A), P never rises above 0",
        "stays at P ~ -1",
        "; ".join(
            f"{k}: P rises to {v[0]:.3f} at {v[1]:.2f} s"
            + (
                f", back to P <= -0.9 at {v[2]:.2f} s"
                if math.isfinite(v[2]) and v[0] > -0.9
                else ""
            )
            for k, v in kept.items()
        ),
        all(v[0] < 0.0 for v in kept.values()),
    )
    free = ctx.run("fig13_free")
    rep.values.update(free_t_reach=float(free.t_reach), free_t_stop=float(free.t_stop))
    rep.row(
        "Without currents the energy does not localize (the free reference, configs/"
        "fig13_free.toml)",
        "(not shown in the paper)",
        f"free system: never P <= -0.9 until {stop_text(free)}",
        not math.isfinite(float(free.t_reach)),
    )
    fig = fig13_figure(
        panels, title="Fig. 13: feedback (22), small magnets, E(0) = 30, P(0) = 0.02"
    )
    rep.pngs.append(ctx.save(fig, "fig13.png"))
    return rep
