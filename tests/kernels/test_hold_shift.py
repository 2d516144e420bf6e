"""The sign of the zero-order hold's t_reach shift (docs/ROBUSTNESS.md): held currents make
the localization mostly earlier, not half a period late: the median shift of t_reach against
the continuous controller is negative at 0.05 s and 0.1 s, and only a minority of the states
localize later."""

from __future__ import annotations

import tomllib

import numpy as np

from sweep.config import config_from_dict
from sweep.engine.batch import evaluate_points
from sweep.store import Grid
from tests._configs import small_sweep

GRID = {
    "E0": "[10.0, 20.0, 30.0]",
    "P0": "[-0.6, -0.3, 0.0, 0.3]",
    "Delta0": "{start = 0.0, stop = 6.283185307179586, num = 8, endpoint = false}",
    "i0": "[0.35]",
    "eta": "[0.2]",
    "update_period": "[0.001, 0.05, 0.1]",
}


def test_the_hold_makes_t_reach_earlier_in_the_median():
    text = small_sweep(t_end=12.0, chunk_points=288, grid=GRID, extra="")
    cfg = config_from_dict(tomllib.loads(text))
    pts = Grid.from_config(cfg, 1).points(0)
    out = evaluate_points(cfg, pts)
    t = out["t_reach"].reshape(-1, 3)  # update_period is the last (fastest) dimension
    base = t[:, 0]  # one step: the continuous controller to within a step
    for j, T in ((1, 0.05), (2, 0.1)):
        both = np.isfinite(base) & np.isfinite(t[:, j]) & (base > 0)
        shift = (t[:, j] - base)[both]
        assert both.sum() >= 30, both.sum()
        assert np.median(shift) < 0, (T, np.median(shift))
        assert np.mean(shift > 0) < 0.5, (T, np.mean(shift > 0))
