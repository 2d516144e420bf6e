"""Grid points that start on a verdict threshold.

The verdict's tie rule: a trajectory has reached its target when s >= s_reach (s = -P for
target 2, +P for target 1). At t = 0 this is decided from the exact initial state, not from
the rounded state the integrator starts from: from the grid's (or [simulate]'s) P0, s = sign
P0, wherever the plant's own rig maps (E0, P0, Delta0) to the initial state (a nominal sweep,
and sampled rigs with controller = "true"; with controller = "nominal" the plant's P(0) is
not P0, and s comes from its initial state). The same comparison runs on every path (full,
averaged, realistic loop) in ``kernels._loop``. A grid P0 with sign P0 = s_reach therefore
counts as reached at t = 0, but a trajectory one rounding away would not: such rows are
warned about (``threshold_warnings``), and the fix is to move the grid off the threshold.
The hold (s < s_hold after reaching) and the energy floor (E < e_floor E(0); E/E(0) = 1 at
t = 0) are warned about the same way.
"""

from __future__ import annotations

import numpy as np

from .grid import grid_values

__all__ = ["THRESHOLD_RTOL", "threshold_warnings"]

#: relative distance to a threshold below which an initial state is "on" it
THRESHOLD_RTOL = 1e-9


def _near(x: np.ndarray, threshold: float) -> np.ndarray:
    return np.abs(x - threshold) <= THRESHOLD_RTOL * max(abs(threshold), 1e-300)


def threshold_warnings(cfg) -> list[str]:
    """threshold_warnings(cfg) -> one "warning: ..." line per verdict threshold that grid rows
    start on (within a relative THRESHOLD_RTOL), naming the rows (the grid's P0 values) and
    their number of points; [] when none does or the grid has no P0."""
    entries = cfg.grid.entries()
    if "P0" not in entries:
        return []
    p0 = np.asarray(grid_values("P0", entries["P0"]), np.float64)
    sign = 1.0 if cfg.control.target == 1 else -1.0
    s0 = sign * p0
    per_row = int(np.prod([len(v) for v in cfg.grid_coords().values()])) // max(p0.size, 1)
    who = f"s = {'+' if sign > 0 else '-'}P for target {cfg.control.target}"
    out = []
    for key, value in (("s_reach", cfg.success.s_reach), ("s_hold", cfg.success.s_hold)):
        hit = _near(s0, value)
        if not hit.any():
            continue
        rows = ", ".join(f"{v:g}" for v in p0[hit])
        rule = (
            "they count as reached at t = 0 (s >= s_reach, from the exact P0), a state one "
            "rounding away would not"
            if key == "s_reach"
            else "their verdict starts on the hold threshold (s < s_hold loses it)"
        )
        out.append(
            f"warning: grid.P0 = {rows} ({int(hit.sum())} of {p0.size} rows, {per_row} points "
            f"each) starts at {who} within a relative {THRESHOLD_RTOL:g} of success.{key} = "
            f"{value:g}: {rule}; move P0 off the threshold"
        )
    if _near(np.array([1.0]), cfg.success.e_floor)[0]:
        out.append(
            f"warning: success.e_floor = {cfg.success.e_floor:g} is within a relative "
            f"{THRESHOLD_RTOL:g} of E/E(0) = 1 at t = 0: every grid point starts on the energy "
            "floor"
        )
    return out
