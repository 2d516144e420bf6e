"""The coarse screen of a multi-fidelity sweep (``[multifidelity] screen = "coarse"``): the full
model at ``screen_dt`` (4 x integrator.dt by default) everywhere, and a trust rule that reads
what the screen measured.

Each point's *margins* are its signed distances to the thresholds of its verdict (SPEC
section 3; s = sign P the share on the target pendulum):

- ``reach`` (not reached): s_reach - max s, how far the share stayed below s_reach;
- ``hold`` (success): s_low - s_hold, how near the share came to losing the hold after t_reach
  (s_low: the metric ``kernels.SCREEN_METRICS["s_low"]``);
- ``floor`` (reached, then lost): ln(E(t_stop) / (e_floor E0)), how far above the energy floor
  the hold was lost (a loss just above the floor is a success at a slightly different step);
- ``time`` (reached): t_end - t_reach, s.

The step error of each margin is measured, not assumed: a *pilot* sample of the grid (drawn
by grid index, ``pilot_fraction``) goes to the full model at integrator.dt first, and the
error of margin k is the ``margin_quantile`` (the order statistic at or above it) of
|margin_screen - margin_dt| over the pilot points where the screen has that margin (infinite
where the dt run has none: the verdict changed). A screen verdict is *untrusted* when any of
its margins lies within its error, when its verdict at 2 x screen_dt differs
(``step_check``), when it has no margin the rule can judge (a status stop; fewer pilot
samples of its kind than 1 / (1 - margin_quantile)), and on the pilot itself. The
multi-fidelity flood then follows the full model's disagreements.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import Config
from ..store import Grid, read_chunks

#: the margins of a verdict (module docstring), in the order the rule reads them
MARGINS = ("reach", "hold", "floor", "time")
MARGIN_UNITS = {"reach": "1", "hold": "1", "floor": "1", "time": "s"}
MARGIN_NAMES = {
    "reach": "s_reach - max s where never reached",
    "hold": "s_low - s_hold where successful",
    "floor": "ln(E(t_stop) / (e_floor E0)) where the hold was lost",
    "time": "t_end - t_reach where reached",
}
#: the metrics ``margins`` reads
MARGIN_INPUTS = ("P_min", "P_max", "t_reach", "status", "success", "held", "E_end", "s_low")
#: the seed of the pilot's draw (a constant: the pilot is part of the rule, not of the run)
PILOT_SEED = 0x5C4EE7


def margins(metrics: dict[str, np.ndarray], E0: np.ndarray, cfg: Config) -> dict[str, np.ndarray]:
    """margins(metrics, E0, cfg) -> {margin: float64 array}: each point's margins to the
    thresholds of its verdict (module docstring), NaN where that margin does not apply.

    ``metrics``: the metric arrays of the points (``s_low`` among them), E0 their initial
    energies (rad^2 s^-2).
    """
    th = cfg.success
    P_min = np.asarray(metrics["P_min"], np.float64)
    P_max = np.asarray(metrics["P_max"], np.float64)
    s_peak = -P_min if cfg.control.target == 2 else P_max
    t_reach = np.asarray(metrics["t_reach"], np.float64)
    reached = np.isfinite(t_reach)
    ok = np.asarray(metrics["status"]) == 0
    success = np.asarray(metrics["success"]) == 1
    lost = reached & ok & (np.asarray(metrics["held"]) == 0)
    E_end = np.asarray(metrics["E_end"], np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        floor = np.log(E_end / (th.e_floor * np.asarray(E0, np.float64)))
    s_low = np.asarray(metrics["s_low"], np.float64)
    nan = np.full(P_min.shape, np.nan)
    return {
        "reach": np.where(~reached & ok, th.s_reach - s_peak, nan),
        "hold": np.where(success, s_low - th.s_hold, nan),
        "floor": np.where(lost, floor, nan),
        "time": np.where(reached & ok, cfg.integrator.t_end - t_reach, nan),
    }


def read_whole(g, name: str, grid: Grid, fill) -> np.ndarray:
    """A whole variable of the store group ``g``; chunks that cannot be read (damage) as
    ``fill``."""
    return read_chunks(g[name], grid, fill)[0]


def grid_E0(grid: Grid) -> np.ndarray:
    """Each grid point's E0 (rad^2 s^-2), broadcast over the grid's shape."""
    return np.broadcast_to(
        grid.coords["E0"].reshape([-1 if d == "E0" else 1 for d in grid.dims]), grid.shape
    )


def screen_margins(g, grid: Grid) -> dict[str, np.ndarray]:
    """The screen's margins as its pass stored them (``margin_<k>``), over the grid."""
    return {k: read_whole(g, f"margin_{k}", grid, np.nan) for k in MARGINS}


def stored_margins(g, grid: Grid, cfg: Config, where: np.ndarray) -> dict[str, np.ndarray]:
    """The margins of the metrics the store holds at the points ``where`` (bool over the
    grid; the full model's there once it decided them), 1-D in C order of ``where``."""
    stored = {n: read_whole(g, n, grid, np.nan)[where] for n in MARGIN_INPUTS}
    return margins(stored, grid_E0(grid)[where], cfg)


def judged(m: dict[str, np.ndarray]) -> np.ndarray:
    """Bool: the point has a margin of its verdict (success: hold; lost: floor; not reached:
    reach); the others (status stops, a reached verdict the metrics cannot place) cannot be
    judged."""
    return np.isfinite(m["reach"]) | np.isfinite(m["hold"]) | np.isfinite(m["floor"])


def pilot_mask(shape: tuple[int, ...], fraction: float) -> np.ndarray:
    """pilot_mask(shape, fraction) -> bool grid: the pilot points, drawn by flat grid index
    with a fixed seed (the same for any chunking, worker count or resume)."""
    n = math.prod(shape)
    draw = np.random.default_rng(PILOT_SEED).random(n)
    pick = draw < fraction
    if not pick.any() and n:
        pick[int(np.argmin(draw))] = True  # at least one point
    return pick.reshape(shape)


@dataclass(frozen=True)
class MarginErrors:
    """The coarse screen's step error of each margin, measured on the pilot.

    ``error[k]``: the margin_quantile of |margin_screen - margin_dt| (inf: not enough pilot
    samples, or the verdict changed on more than that share of them); ``samples[k]``: the
    pilot points with that margin at the screen's step.
    """

    error: dict[str, float]
    samples: dict[str, int]

    @classmethod
    def measure(
        cls, screen: dict[str, np.ndarray], fine: dict[str, np.ndarray], quantile: float
    ) -> MarginErrors:
        """MarginErrors.measure(screen, fine, quantile): ``screen`` and ``fine`` the pilot
        points' margins at screen_dt and at integrator.dt."""
        need = math.ceil(1 / (1 - quantile) - 1e-9)
        error, samples = {}, {}
        for k in MARGINS:
            have = np.isfinite(screen[k])
            d = np.abs(screen[k][have] - fine[k][have])
            d[~np.isfinite(d)] = np.inf  # the margin is gone at dt: the verdict changed
            samples[k] = int(have.sum())
            error[k] = (
                float(np.quantile(d, quantile, method="higher")) if d.size >= need else math.inf
            )
        return cls(error, samples)

    def untrusted(self, m: dict[str, np.ndarray]) -> np.ndarray:
        """Bool: a margin within its error, or no margin the rule can judge."""
        out = ~judged(m)
        for k in MARGINS:
            with np.errstate(invalid="ignore"):
                out |= np.abs(m[k]) <= self.error[k]  # NaN (no such margin) compares False
        return out

    def line(self) -> str:
        """The errors for `sweep run` and `sweep status`."""
        parts = []
        for k in MARGINS:
            e = self.error[k]
            shown = "cannot judge" if math.isinf(e) else f"{e:.3g}"
            unit = " s" if MARGIN_UNITS[k] == "s" and not math.isinf(e) else ""
            parts.append(f"{k} {shown}{unit} ({self.samples[k]})")
        return "margin errors from the pilot (samples): " + ", ".join(parts)


__all__ = [
    "MARGINS",
    "MARGIN_INPUTS",
    "MARGIN_NAMES",
    "MARGIN_UNITS",
    "MarginErrors",
    "grid_E0",
    "judged",
    "margins",
    "pilot_mask",
    "read_whole",
    "screen_margins",
    "stored_margins",
]
