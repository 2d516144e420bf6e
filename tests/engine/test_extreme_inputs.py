"""No metric is ever infinite, at the extremes of what a config accepts (issue 22, B14): the
largest allowed E0 and the smallest positive one, P0 = -1 and +1, Delta0 and the gains at the
largest finite float, on the full model and both averaged forms; the open loop's A, B and tk
at their extremes on the full model. Each config is built through the schema, so every
point is an accepted input."""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest

from sweep.config import ConfigError, config_from_dict
from sweep.engine.batch import evaluate_points
from sweep.store import variables

BIG = sys.float_info.max
TINY = 5e-324  # the smallest positive float64
FLOATS = [v for v, (dt, _) in variables().items() if dt == "float64"]


def largest_e0(model: dict) -> float:
    """The largest E0 the schema accepts at |P0| = 1 (read from its refusal of E0 = 1e308)."""
    with pytest.raises(ConfigError) as err:
        config_from_dict({"model": model, "grid": {"E0": 1e308, "P0": 1.0}})
    return float(re.search(r"E0 <= (\S+) rad2 s-2", str(err.value))[1])


def points_of(cfg) -> dict[str, np.ndarray]:
    coords = cfg.grid_coords()
    mesh = np.meshgrid(*coords.values(), indexing="ij")
    return {d: m.reshape(-1) for d, m in zip(coords, mesh, strict=True)}


@pytest.mark.parametrize(
    "model, law, gains",
    [
        ({"kind": "full"}, "feedback_decay", {"i0": [0.0, BIG], "eta": [0.0, BIG]}),
        ({"kind": "averaged"}, "feedback_decay", {"i0": [0.0, BIG], "eta": [0.0, BIG]}),
        ({"kind": "averaged", "averaged_form": "epd"}, "feedback", {"i0": [0.0, 0.35, BIG]}),
        (
            {"kind": "full"},
            "open_loop",
            {"A": [-BIG, 0.0, BIG], "B": [-BIG, 0.0, BIG], "tk": [TINY, BIG]},
        ),
    ],
    ids=["full", "envelope", "epd", "full-open-loop"],
)
def test_no_metric_is_infinite_at_the_extremes_of_accepted_inputs(model, law, gains):
    e_max = largest_e0(model)
    cfg = config_from_dict(
        {
            "model": model,
            "control": {"law": law},
            "integrator": {"dt": 1e-3, "t_end": 1.0, "averaged_dt": 0.1},
            "grid": {
                "E0": [TINY, e_max],
                "P0": [-1.0, 1.0],
                "Delta0": [-BIG, BIG] if law != "open_loop" else [0.0],
                **gains,
            },
        }
    )
    points = points_of(cfg)
    out = evaluate_points(cfg, points)
    for name in FLOATS:
        values = np.asarray(out[name], dtype=np.float64)
        assert not np.isinf(values).any(), (
            name,
            {k: v[np.isinf(values)] for k, v in points.items()},
        )
    # the largest allowed E0 starts inside the model: all of it in pendulum 1, at rest at its
    # largest angle, no current: it never leaves the validity bound (status 2)
    ordinary = (points["E0"] == e_max) & (points["P0"] == 1.0)
    for g, quiet in {"i0": 0.0, "A": 0.0, "B": 0.0, "tk": BIG}.items():
        if g in gains:
            ordinary &= points[g] == quiet
    assert ordinary.any() and (np.asarray(out["status"])[ordinary] != 2).all(), out["status"]
