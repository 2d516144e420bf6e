"""Why a trajectory failed, from what a store records (`sweep status`'s reasons).

A failed trajectory (``success`` 0) has exactly one reason, the first that applies:

- ``fault_<meaning>``: it stopped on a numerical fault, by status code (``kernels.Status``
  that is neither ok nor the singular boundary: non_finite_state, left_model_validity);
- ``lost_hold``: it reached s_reach and fell below s_hold (``held`` = 0);
- ``energy_floor``: it never reached s_reach and stopped with E < e_floor E(0) (status ok,
  ``t_stop`` before t_end: the energy floor is the only other stop of a trajectory that
  neither reached nor faulted);
- ``never_reached``: it never reached s_reach by t_end (or froze at the singular boundary
  before reaching).

A nominal store holds ``success``, ``held``, ``status`` and ``t_stop`` per point, so the
reasons are derived there. An uncertain store holds aggregates only: its sweep records the
share of its sampled rigs that failed for each reason (``REASON_VARS``, computed by
``reason_shares`` from the per-sample metrics); a store made before them has no reasons.
"""

from __future__ import annotations

import numpy as np

import kernels as K

from ..store import StoreVar

#: the status codes that are faults (neither ok nor the singular boundary), with meanings
FAULTS: tuple[tuple[int, str], ...] = tuple(
    (int(s), s.meaning) for s in K.Status if s not in (K.Status.OK, K.Status.SINGULAR)
)
#: the reasons of a failure, in the order they are tested and shown
REASONS: tuple[str, ...] = (
    "never_reached",
    "lost_hold",
    "energy_floor",
    *(f"fault_{m}" for _, m in FAULTS),
)
#: how `sweep status` heads each reason
REASON_TITLES = {
    "never_reached": "never reached",
    "lost_hold": "lost hold",
    "energy_floor": "energy floor",
    **{f"fault_{m}": f"fault {c} ({m})" for c, m in FAULTS},
}
_WHY = {
    "never_reached": "never reached s_reach by t_end",
    "lost_hold": "reached s_reach, then fell below s_hold",
    "energy_floor": "never reached s_reach and stopped at E < e_floor E(0)",
    **{f"fault_{m}": f"stopped on status {c} ({m})" for c, m in FAULTS},
}
#: the uncertain sweep's per-point share of sampled rigs that failed for each reason
REASON_VARS: tuple[StoreVar, ...] = tuple(
    StoreVar(
        f"fail_{r}",
        "float64",
        float("nan"),
        "1",
        f"share of the sampled rigs that failed: {_WHY[r]}",
        {"valid_range": [0.0, 1.0], "cell_methods": "sample: mean"},
    )
    for r in REASONS
)
#: the per-point variables the reasons of a nominal store are derived from
NEEDED = ("success", "held", "status", "t_stop")


def classify(values: dict[str, np.ndarray], t_end: float, dt: float) -> dict[str, np.ndarray]:
    """classify(values, t_end, dt) -> {reason: bool array}: each failed trajectory under
    exactly one reason (module docstring); ``values`` holds NEEDED (any equal shapes),
    ``t_end`` and the model's step ``dt`` in s."""
    success = np.asarray(values["success"]) == 1
    held = np.asarray(values["held"])
    status = np.asarray(values["status"])
    t_stop = np.asarray(values["t_stop"], np.float64)
    failed = ~success
    out: dict[str, np.ndarray] = {}
    left = failed.copy()
    faults = {}
    for code, meaning in FAULTS:
        faults[f"fault_{meaning}"] = left & (status == code)
        left &= status != code
    out["lost_hold"] = left & (held == 0)
    left &= ~out["lost_hold"]
    early = t_stop < t_end - 0.5 * dt
    out["energy_floor"] = left & (held == 255) & (status == int(K.Status.OK)) & early
    left &= ~out["energy_floor"]
    out["never_reached"] = left
    out.update(faults)
    return {r: out[r] for r in REASONS}


def reason_shares(metrics: dict[str, np.ndarray], t_end: float, dt: float) -> dict[str, np.ndarray]:
    """reason_shares(metrics, t_end, dt) -> {"fail_<reason>": (n,) share of the samples}
    of per-sample metrics of shape (n, samples)."""
    return {f"fail_{r}": v.mean(axis=-1) for r, v in classify(metrics, t_end, dt).items()}


def _cells(grid, gains: tuple[str, ...]) -> tuple[tuple[int, ...], list[tuple[float, ...]]]:
    """The axes summed over for a gain setting, and every setting's gain values."""
    axes = tuple(i for i, d in enumerate(grid.dims) if d not in gains)
    mesh = np.meshgrid(*(grid.coords[d] for d in gains), indexing="ij")
    return axes, [
        tuple(float(m.flat[i]) for m in mesh) for i in range(mesh[0].size)
    ] if gains else []


def reason_lines(grid, done: np.ndarray, attrs, gains: tuple[str, ...], read) -> list[str]:
    """The reasons of the failures of a store's done points (`sweep status`): over all of
    them, then per gain setting (one row each, in % of the setting's done points); a store
    that does not record them says so. ``read(name)`` gives a variable's values on the grid
    (None: the store lacks it)."""
    prob = read("success_prob")
    uncertain = prob is not None
    if uncertain:
        shares = {r: read(f"fail_{r}") for r in REASONS}
        if any(v is None for v in shares.values()):
            return [
                "reasons          not recorded: this uncertain store predates the per-point "
                "reason shares (fail_*); `sweep run --overwrite` of its config records them"
            ]
        success = prob
    else:
        values = {n: read(n) for n in NEEDED}
        lacking = [n for n, v in values.items() if v is None]
        lacking += [f"the {a} attribute" for a in ("t_end", "dt") if attrs.get(a) is None]
        if lacking:
            return [f"reasons          not recoverable: the store lacks {', '.join(lacking)}"]
        t_end, dt = float(attrs.get("t_end")), float(attrs.get("dt"))
        shares = {r: v.astype(np.float64) for r, v in classify(values, t_end, dt).items()}
        success = (values["success"] == 1).astype(np.float64)
    n_done = int(done.sum())
    what = "sampled rigs" if uncertain else "done points"
    total = ", ".join(
        f"{REASON_TITLES[r]} {100 * np.where(done, v, 0).sum() / n_done:.1f} %"
        for r, v in shares.items()
    )
    out = [f"failed, why      {total} (of {what})"]
    if not gains:
        return out
    axes, settings = _cells(grid, gains)
    n = done.sum(axis=axes).reshape(-1)
    cols = {"success": success, **shares}
    sums = {k: np.where(done, v, 0).sum(axis=axes).reshape(-1) for k, v in cols.items()}
    heads = {"success": "success", **{r: REASON_TITLES[r].split(" (")[0] for r in REASONS}}
    widths = {k: max(9, len(h) + 2) for k, h in heads.items()}
    out += [
        "",
        f"success and why the rest failed, by ({', '.join(gains)}), % of the setting's {what}:",
        "".join(f"{d:<10}" for d in gains) + "".join(f"{heads[k]:>{widths[k]}}" for k in cols),
    ]
    for i, values in enumerate(settings):
        cells = "".join(
            f"{100 * sums[k][i] / n[i]:>{widths[k]}.1f}" if n[i] else f"{'-':>{widths[k]}}"
            for k in cols
        )
        out.append("".join(f"{v:<10.4g}" for v in values) + cells)
    legend = "; ".join(f"fault {c} = status {c} ({m})" for c, m in FAULTS)
    out.append(f"({legend})")
    return out
