"""The parent side's results of the peer comparison: ``Comparison`` (rows measured on one
machine, the ratios of the project's rate to each peer's), its report (``build_report``) and
the label agreement of every row and of `sweep run` with the project's integrator
(``agreement``, ``sweep_agreement``)."""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass, field

import _harness as H
from run_all_rows import FAMILY, SAME_SETTING, sweep_targets, targets

# -- the parent -------------------------------------------------------------------------------


def _labels(s: str):
    import numpy as np

    return np.frombuffer(s.encode(), np.uint8) == ord("1")


@dataclass
class Comparison:
    """Rows measured on one machine: ratios of the project's full-horizon rate to each peer's.

    machine: as the measuring process saw it; n_steps: steps of the full horizon; rows:
    {name: result of ``measure``}; sweep: the `sweep run` results, if run; agree: label
    agreement of each row with the project; registers: under an ISA limit, the widest vector
    registers of code compiled under it (``_harness.vector_registers``).
    """

    machine: H.Machine
    n_steps: int
    rows: dict[str, dict]
    sweep: dict | None = None
    agree: dict[str, dict] = field(default_factory=dict)
    registers: dict | None = None

    def ok(self, name: str) -> bool:
        r = self.rows.get(name)
        return r is not None and not r.get("failed")

    def rate(self, name: str, walls: Sequence[float] | None = None) -> float:
        """Trajectory-steps of the full horizon per second (median wall)."""
        r = self.rows[name]
        return r["B"] * self.n_steps / statistics.median(walls or r["walls"])

    def reference(self, peer: str) -> str | None:
        """The fastest 2-core row of ``peer`` or of its variants (``FAMILY``): the peer at its
        best on this CPU, or None."""
        names = [
            n
            for n, r in self.rows.items()
            if self.ok(n)
            and FAMILY.get(r["peer"], r["peer"]) == peer
            and r["cores"] == 2
            and n != "project"
        ]
        return max(names, key=self.rate, default=None)

    def ratio(self, name: str, of: str = "project") -> tuple[float, list[float]]:
        """(rate(of) / rate(name), the per-round ratios where both have the same rounds)."""
        value = self.rate(of) / self.rate(name)
        a, b = self.rows[of]["round_walls"], self.rows[name]["round_walls"]
        per = []
        if len(a) > 1 and len(a) == len(b):
            per = [self.rate(of, x) / self.rate(name, y) for x, y in zip(a, b, strict=True)]
        return value, per

    @property
    def targets(self) -> dict[str, float]:
        return targets(self.machine)

    @property
    def ratios(self) -> dict[str, float]:
        """{peer: project / the peer's reference row} for every target peer that was run."""
        if not self.ok("project"):
            return {}
        out = {}
        for peer in self.targets:
            ref = self.reference(peer)
            if ref is not None:
                out[peer] = self.ratio(ref)[0]
        return out

    def markdown(self) -> str:
        return build_report(self)


def _cell(value: float, per: list[float]) -> str:
    return f"{value:.2f} [{min(per):.2f}-{max(per):.2f}]" if per else f"{value:.2f}"


def build_report(c: Comparison) -> str:
    """The rows table, the target ratios, the same-setting pairs, `sweep run`, disagreements."""
    first = next(iter(c.rows.values()))
    n_steps = c.n_steps
    L = [
        f"Problem: full model, feedback law (22), the rig of the benchmark config, i0 in "
        f"[0.05, 0.5] A, RK4 dt = {first['dt']:g} s, t_end = {first['t_end']:g} s ({n_steps} "
        f"steps), float64, random (E0, P0, Delta0) (seed {first['seed']}); "
        f"{len(first.get('round_walls', [])) or 1} round(s) over all rows, each "
        f"{first['repeats']} timed repeats after two warm-up calls; median (best) of all. "
        + (
            "JAX rows of 2 cores: two XLA CPU devices in one process (--jax-parallel devices)."
            if first.get("jax_parallel") == "devices"
            else "JAX rows of 2 cores: one process per core, pinned before JAX starts, each "
            "half of the batch (as `sweep run`'s workers)."
        ),
        "",
        "| run | cores | XLA vector width | B | steps done / traj | wall s median (best) | "
        "Mtraj-steps/s (full horizon) | per CPU-s | compile s | other load (cores) | "
        "peak RSS MB | labels agree |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, r in c.rows.items():
        if r.get("failed"):
            L.append(
                f"| {name} | | | {r.get('B', '')} | failed: {r.get('error', '')[:160]} |" + " |" * 7
            )
            continue
        med, best = statistics.median(r["walls"]), min(r["walls"])
        cpus = [x for x in r.get("cpus", []) if x == x]
        per_cpu = r["B"] * n_steps / statistics.median(cpus) / 1e6 if cpus else math.nan
        a = c.agree.get(name)
        ag = f"{a['agree'] * 100:.2f}% of {a['n']}" if a else ""
        L.append(
            f"| {name} | {r['cores']} | {r.get('xla_width', '')} | {r['B']} | "
            f"{r['steps'] / r['B']:.0f} | {med:.3f} ({best:.3f}) | {c.rate(name) / 1e6:.2f} | "
            f"{per_cpu:.2f} | {r.get('compile_s', math.nan):.1f} | "
            f"{r.get('other_cores', math.nan):.2f} | {r.get('peak_rss_mb', math.nan):.0f} | {ag} |"
        )
    sw = c.sweep if c.sweep and not c.sweep.get("failed") else None
    st = sweep_targets(c.machine)
    L += [
        "",
        "Ratios project / peer of full-horizon rates (median walls; [range of the per-round "
        f"ratios]) against the peer's fastest 2-core row, SPEC section 7 targets for this CPU "
        f"kind ({c.machine.kind}):",
        "",
        "| peer (reference row) | target | project integrator (2 cores) | met | "
        "`sweep run`, cold cache | `sweep run`, warm cache | `sweep run` target | met |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for peer, tgt in c.targets.items():
        ref = c.reference(peer)
        if ref is None or not c.ok("project"):
            L.append(f"| {peer} | >= {tgt:g} | not run | | | | | |")
            continue
        value, per = c.ratio(ref)
        cells = ["not run", "not run"]
        met_sw, tgt_sw = "", st.get(peer)
        if sw:
            rs = [sw["B"] * n_steps / sw[k] / c.rate(ref) for k in ("cold_wall", "warm_wall")]
            cells = [f"{x:.2f}" for x in rs]
            if tgt_sw is not None:
                met_sw = "yes" if min(rs) >= tgt_sw else "NO"
        L.append(
            f"| {peer} ({ref}) | >= {tgt:g} | {_cell(value, per)} | "
            f"{'yes' if value >= tgt else 'NO'} | {cells[0]} | {cells[1]} | "
            f"{'>= ' + format(tgt_sw, 'g') if tgt_sw is not None else '-'} | {met_sw} |"
        )
    extra = [
        f"{a} / {b} = {_cell(*c.ratio(b, of=a))}" for a, b in SAME_SETTING if c.ok(a) and c.ok(b)
    ]
    if extra:
        L += ["", "Same-setting pairs: " + "; ".join(extra) + "."]
    if c.registers:
        L += [
            "",
            f"ISA limit ({c.machine.limit_text()}) checked: the widest vector registers in "
            f"code compiled under it are {c.registers.get('xla')} (XLA) and "
            f"{c.registers.get('numba')} (numba); zmm = 512-bit, ymm = 256, xmm = 128.",
        ]
    costs = {n: r["cost"] for n, r in c.rows.items() if r.get("cost")}
    if costs:
        L += ["", "XLA cost analysis of one RK4 step, per trajectory: " + "; ".join(
            f"{n}: {v.get('flops', math.nan):.0f} flops, {v.get('transcendentals', math.nan):.0f} "
            f"transcendentals, {v.get('bytes accessed', math.nan):.0f} bytes"
            for n, v in costs.items()
        ) + "."]  # fmt: skip
    if sw:
        cold, warm = sw["cold_wall"], sw["warm_wall"]
        fixed, fixed_w = sw["fixed_cold_wall"], sw["fixed_warm_wall"]

        def marginal(wall, fix):
            net = wall - fix
            return f"{sw['B'] * n_steps / net / 1e6:.2f}" if net > 0.1 * wall else "n/a"

        cw, cw_max = cold / warm, st["cold_over_warm"]
        per = [c_ / w_ for c_, w_ in zip(sw.get("cold_walls", []), sw.get("warm_walls", []),
                                         strict=True)]  # fmt: skip
        cw_range = (
            f" [{min(per):.2f}-{max(per):.2f}] over {len(per)} rounds" if len(per) > 1 else ""
        )
        if sw["B"] == 16384:
            cw_txt = f"target <= {cw_max:g} at 16k points: {'yes' if cw <= cw_max else 'NO'}"
        else:
            cw_txt = f"the target <= {cw_max:g} holds at 16k points, not judged at {sw['B']}"
        L += [
            "",
            f"`sweep run`: {sw['B']} grid points, {sw['workers']} local workers (one core each), "
            f"chunk_points {sw['chunk']}, the workers' compilation cache in a fresh directory "
            f"(medians of {len(sw.get('cold_walls', [cold]))} rounds): "
            f"{cold:.2f} s end to end cold ({sw['B'] * n_steps / cold / 1e6:.2f} M traj-steps/s), "
            f"{warm:.2f} s warm, the same command again ({sw['B'] * n_steps / warm / 1e6:.2f} M "
            f"traj-steps/s); cold / warm = {cw:.2f}{cw_range} ({cw_txt}). Fixed costs "
            f"(the same grid at t_end = 10 dt: start-up, dask, compile, store): {fixed:.2f} s "
            f"cold, {fixed_w:.2f} s warm; marginal rate {marginal(cold, fixed)} M traj-steps/s "
            f"cold, {marginal(warm, fixed_w)} warm. Most other load during a run: "
            f"{sw['other_cores']:.2f} cores. Labels vs the project's integrator on the same grid "
            f"points: {sw.get('agree_txt', 'n/a')} (warm run: {sw.get('warm_agree_txt', 'n/a')}).",
        ]
    elif c.sweep is not None:
        L += ["", f"`sweep run`: {c.sweep.get('error', 'not available')}"]
    L += [
        "",
        "Label disagreements with the project (index: margin from a threshold, see "
        "`peers.margins`):",
    ]
    bad = [(n, a) for n, a in c.agree.items() if a["disagree"]]
    for name, a in bad:
        pairs = ", ".join(
            f"{j}: {m:.1e}" for j, m in zip(a["disagree"], a.get("margins", []), strict=False)
        )
        L.append(f"- {name}: {len(a['disagree'])} of {a['n']} ({pairs})")
    if not bad:
        L.append("- none")
    return "\n".join(L)


def agreement(c: Comparison, payload: dict) -> dict[str, dict]:
    """Label agreement of every row with the project's labels (on its first B points), and the
    margins (distance from a threshold) of the disagreeing trajectories (one child)."""
    import numpy as np

    if not c.ok("project"):
        return {}
    ref = _labels(c.rows["project"]["labels"])
    out = {}
    for name, r in c.rows.items():
        if not c.ok(name):
            continue
        lab = _labels(r["labels"])
        n = min(len(lab), len(ref))  # the first points are the same points (make_points)
        diff = np.flatnonzero(lab[:n] != ref[:n])
        out[name] = {"n": n, "agree": 1.0 - len(diff) / n, "disagree": diff.tolist()}
    union = sorted({j for a in out.values() for j in a["disagree"]})
    if union:
        m = H.call(
            "run_all_child:margins_at",
            dict(payload, n=len(ref), idx=union),
            env=H.child_env(cores=1, isa=payload.get("isa")),
        ).result
        lookup = dict(zip(union, m, strict=True))
        for a in out.values():
            a["margins"] = [lookup[j] for j in a["disagree"]]
    return out


def sweep_agreement(sw: dict, payload: dict) -> None:
    """Labels of the sweep's cold and warm stores against the integrator on the same grid."""
    import numpy as np

    try:
        ref = H.call(
            "run_all_child:labels_on_grid",
            dict(payload, config=sw["config"], cores=2),
            env=H.child_env(cores=2, isa=payload.get("isa")),
        ).result
    except RuntimeError as err:
        sw["agree_txt"] = sw["warm_agree_txt"] = f"n/a (the integrator on the grid failed: {err})"
    else:
        lab = _labels(ref["labels"])
        sw["agree_txt"] = f"{np.mean(lab == sw['labels']) * 100:.2f}% of {len(lab)}"
        sw["warm_agree_txt"] = f"{np.mean(lab == sw['warm_labels']) * 100:.2f}% of {len(lab)}"
        sw["steps"] = ref["steps"]
    sw.pop("labels")
    sw.pop("warm_labels")
