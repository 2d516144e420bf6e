"""`sweep refine STORE --x DIM --y DIM [--levels K]`: the success boundary of a 2-D slice at the
resolution of a grid 2^K times finer, computed only where the boundary is.

The slice's coarse grid (from the store) spans a *fine lattice* with 2^K lattice steps per
coarse cell: (n_x - 1) 2^K + 1 by (n_y - 1) 2^K + 1 points (coordinates interpolated
linearly inside each coarse cell). A quadtree over it starts from the coarse cells; a cell
is split into four (its edge midpoints and centre evaluated) when the labels known on its
boundary (corners, and points that neighbouring splits put on its edges) are not all equal;
splitting stops at cells of one lattice step. A cell whose known boundary labels all agree
keeps that label inside. Each level's new points are integrated together, in dense batches on
Dask workers, with the store's own config (model, law, integrator), so they are the points a
uniform fine sweep would compute, value for value.

Written into the store's group ``refine/<x>-<y>[/<dim>=<value>...]`` (an annotation: `sweep
run` ignores it; ``group_name``: each value of the other dimensions with as many digits as
tell it from every other value of its dimension, at least 6 significant ones as in stores
written before; the exact values in the group's ``selection`` attribute), replacing an
earlier refinement of the same slice as a whole: the lattice coordinates, ``success`` on the
lattice (evaluated or filled), ``evaluated`` (1 where integrated or taken from the store), and
the boundary points ``boundary_x``, ``boundary_y``: midpoints between lattice neighbours one
step apart with different labels. A smooth boundary crossing c coarse cells costs about
5 c (2^K - 1) evaluations, against ((n - 1) 2^K + 1)^2 for the uniform fine grid.
"""

from __future__ import annotations

import time
from contextlib import ExitStack
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import MULTIFIDELITY, ConfigError

UNKNOWN = 255


@dataclass
class RefineReport:
    """What a refinement did (lattice shape, evaluations, boundary points, the group)."""

    group: str
    levels: int
    coarse_shape: tuple[int, int]
    fine_shape: tuple[int, int]
    coarse_points: int
    evaluations: int
    rounds: int
    success: np.ndarray
    evaluated: np.ndarray
    x: np.ndarray
    y: np.ndarray
    boundary: np.ndarray
    wall_s: float = 0.0
    replaced: bool = False  #: an earlier refinement of the same slice was replaced

    @property
    def total(self) -> int:
        """Every evaluation the refined map rests on: the store's coarse points and the new."""
        return self.coarse_points + self.evaluations

    @property
    def budget_share(self) -> float:
        """total / the uniform fine grid's points."""
        return self.total / (self.fine_shape[0] * self.fine_shape[1])

    def line(self) -> str:
        return (
            f"refined {self.group}: {self.levels} levels, coarse {self.coarse_shape[0]} x "
            f"{self.coarse_shape[1]} -> {self.fine_shape[0]} x {self.fine_shape[1]} lattice; "
            f"{self.evaluations:,} new evaluations + {self.coarse_points:,} from the store = "
            f"{self.total:,}, {100 * self.budget_share:.1f} % of the uniform fine grid's "
            f"{self.fine_shape[0] * self.fine_shape[1]:,} (target <= 20 %); "
            f"{len(self.boundary):,} boundary points; {self.rounds} rounds, {self.wall_s:.1f} s"
            + ("; replaces the earlier refinement of this slice" if self.replaced else "")
        )


def coord_label(value: float, coords: np.ndarray) -> str:
    """coord_label(value, coords) -> the text of the coordinate ``value`` in a group name: the
    fewest significant digits, 6 at least (the names of stores written before), whose text
    differs from that of every other value in ``coords`` and reads back nearer to ``value``
    than to any of them (so ``--sel DIM=TEXT`` selects it again); 17 digits are exact."""
    value = float(value)
    others = np.asarray(coords, np.float64)
    others = others[others != value]
    for digits in range(6, 18):
        text = f"{value:.{digits}g}"
        back = float(text)
        if all(f"{c:.{digits}g}" != text for c in others) and (
            others.size == 0 or np.min(np.abs(others - back)) > abs(back - value)
        ):
            return text
    return repr(value)


def group_name(x: str, y: str, selection: dict, coords: dict) -> str:
    """group_name(x, y, selection, coords) -> "refine/<x>-<y>[/<dim>=<value>...]": the
    slice's axes, then each selected dimension of several values with ``coord_label``."""
    parts = [f"{d}={coord_label(v, coords[d])}" for d, v in selection.items()
             if len(coords[d]) > 1]  # fmt: skip
    return "/".join([f"refine/{x}-{y}", *parts])


def _selection_text(selection: dict, coords: dict) -> str:
    """The selected values of the dimensions of several values, exactly."""
    return " ".join(f"{d}={float(v)!r}" for d, v in selection.items() if len(coords[d]) > 1)


def _same_selection(a, b: dict) -> bool:
    try:
        return isinstance(a, dict) and set(a) == set(b) and all(float(a[d]) == b[d] for d in b)
    except (TypeError, ValueError):
        return False


def check_group(store: str | Path, group: str, x: str, y: str, fixed: dict, coords: dict) -> bool:
    """check_group(store, group, x, y, fixed, coords) -> whether the store's group ``group``
    holds an earlier refinement of this slice (``fixed``: its exact selection), which the new
    one replaces.

    Raises
    ------
    ConfigError
        The group holds the refinement of another slice (a store written when group names
        had 6 digits) whose slice has no group of its own under its exact name: replacing it
        would lose it; the message names both selections and how to keep both.
    """
    from ..store import open_group

    g = open_group(store)

    def selection(name: str):
        try:
            return dict(g[name].attrs).get("selection")
        except KeyError:
            return None

    old = selection(group)
    if old is None or _same_selection(old, fixed):
        return old is not None
    try:
        exact = group_name(x, y, {d: float(v) for d, v in old.items()}, coords)
        shown = _selection_text(old, coords)
    except (AttributeError, KeyError, TypeError, ValueError):  # not a selection of this store
        exact, shown = "", repr(old)
    if exact and exact != group and _same_selection(selection(exact), old):
        return False  # that slice has its own group: this one is a stale copy of it
    sel = " ".join(f"--sel {t}" for t in shown.split()) if exact else "--sel ..."
    raise ConfigError(
        f"{group} holds the refinement of {shown} (named before refine groups carried "
        f"their selection exactly); refining {_selection_text(fixed, coords)} "
        f"would replace it. Refine that slice again first (`sweep refine {store} --x {x} --y "
        f"{y} {sel}` writes it to {exact or 'its own group'}), then this refinement replaces "
        "the old group"
    )


def fine_axis(values: np.ndarray, levels: int) -> np.ndarray:
    """fine_axis(values, levels) -> the lattice coordinates: 2^levels steps per coarse cell,
    linear inside each cell, the coarse values at every 2^levels-th point."""
    values = np.asarray(values, np.float64)
    m = 2**levels
    frac = np.arange(m) / m
    inner = (values[:-1, None] + np.diff(values)[:, None] * frac[None, :]).reshape(-1)
    return np.concatenate([inner, values[-1:]])


def _boundary_labels(lab: np.ndarray, x0: int, y0: int, h: int) -> np.ndarray:
    """The known labels on the closed boundary of the cell [x0, x0+h] x [y0, y0+h]."""
    edges = (
        lab[x0 : x0 + h + 1, y0],
        lab[x0 : x0 + h + 1, y0 + h],
        lab[x0, y0 : y0 + h + 1],
        lab[x0 + h, y0 : y0 + h + 1],
    )
    v = np.concatenate(edges)
    return v[v != UNKNOWN]


def quadtree(
    coarse: np.ndarray, levels: int, evaluate, max_rounds: int | None = None
) -> tuple[np.ndarray, np.ndarray, int]:
    """quadtree(coarse, levels, evaluate) -> (labels, evaluated, rounds) on the fine lattice.

    Parameters
    ----------
    coarse : numpy.ndarray, shape (n_x, n_y)
        Labels of the coarse grid (small non-negative integers).
    levels : int
        K: 2^K lattice steps per coarse cell.
    evaluate : callable
        ``evaluate(ix, iy) -> labels`` for lattice indices (1-D int arrays); called once per
        round with every new point of the round.

    Returns
    -------
    labels : numpy.ndarray of uint8, lattice shape
        Evaluated or filled label of every lattice point.
    evaluated : numpy.ndarray of bool
        Lattice points with a label of their own (coarse or evaluated).
    rounds : int
        Calls of ``evaluate``.
    """
    coarse = np.asarray(coarse)
    nx, ny = coarse.shape
    m = 2**levels
    shape = ((nx - 1) * m + 1, (ny - 1) * m + 1)
    lab = np.full(shape, UNKNOWN, np.uint8)
    lab[::m, ::m] = coarse
    # leaves: cells (x0, y0, h); start with the coarse cells
    leaves = {(i * m, j * m, m) for i in range(nx - 1) for j in range(ny - 1)}
    rounds = 0
    while max_rounds is None or rounds < max_rounds:
        split = [c for c in leaves if c[2] > 1 and np.unique(_boundary_labels(lab, *c)).size > 1]
        if not split:
            break
        new = set()
        for x0, y0, h in split:
            k = h // 2
            for dx, dy in ((k, 0), (0, k), (k, k), (h, k), (k, h)):
                p = (x0 + dx, y0 + dy)
                if lab[p] == UNKNOWN:
                    new.add(p)
        if new:
            pts = np.array(sorted(new))
            lab[pts[:, 0], pts[:, 1]] = np.asarray(evaluate(pts[:, 0], pts[:, 1]), np.uint8)
            rounds += 1
        for x0, y0, h in split:
            leaves.discard((x0, y0, h))
            k = h // 2
            leaves |= {(x0, y0, k), (x0 + k, y0, k), (x0, y0 + k, k), (x0 + k, y0 + k, k)}
    evaluated = lab != UNKNOWN
    filled = lab.copy()
    for x0, y0, h in leaves:  # every leaf left is uniform on its boundary (or one step wide)
        block = filled[x0 : x0 + h + 1, y0 : y0 + h + 1]
        known = _boundary_labels(lab, x0, y0, h)
        if known.size:
            block[block == UNKNOWN] = known[0]
    return filled, evaluated, rounds


def boundary_points(lab: np.ndarray, evaluated: np.ndarray) -> np.ndarray:
    """boundary_points(lab, evaluated) -> (k, 2) lattice coordinates (half-integers) of the
    midpoints between evaluated lattice neighbours one step apart with different labels."""
    out = []
    for axis in (0, 1):
        a = [slice(None), slice(None)]
        b = [slice(None), slice(None)]
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        both = evaluated[a] & evaluated[b] & (lab[a] != lab[b])
        ix, iy = np.nonzero(both)
        mid = np.stack([ix, iy], axis=1).astype(np.float64)
        mid[:, axis] += 0.5
        out.append(mid)
    return np.concatenate(out) if out else np.zeros((0, 2))


def _lattice_value(fine: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Coordinate at (half-)integer lattice positions."""
    lo = np.floor(pos).astype(int)
    hi = np.minimum(lo + 1, len(fine) - 1)
    return fine[lo] + (fine[hi] - fine[lo]) * (pos - lo)


def run_refine(
    store: str | Path,
    x: str,
    y: str,
    *,
    levels: int = 3,
    sel: list[str] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    client=None,
    var: str = "success",
) -> RefineReport:
    """run_refine(store, x, y, *, levels=3, sel=None, workers=None, scheduler=None,
    client=None) -> RefineReport; the refined slice written into the store's group
    refine/<x>-<y>[/...] (``client``: an existing Dask client instead of a new cluster).

    Raises
    ------
    ConfigError
        Nothing written: not a sweep store, unknown or equal dimensions, a dimension of the
        slice with fewer than 2 values, another dimension with several values and no --sel,
        a slice not fully computed, levels out of 1..10.
    """
    import xarray as xr

    from ..engine.points import evaluate_on_workers, worker_client
    from ..engine.records import Records
    from ..store import StoreLock
    from ..store.dataset import parse_sel
    from .annotations import open_sweep_store, require_nominal, write_group

    t0 = time.perf_counter()
    store = Path(store)
    if not 1 <= levels <= 10:
        raise ConfigError(f"--levels = {levels}: allowed 1..10")
    info, cfg, g = open_sweep_store(store)
    if info.attrs.get("product") == "compare":
        raise ConfigError(f"store {str(store)!r} is a `sweep compare` store; refine a sweep")
    require_nominal(cfg, "sweep refine", store)
    dims = info.dims
    for opt, d in (("--x", x), ("--y", y)):
        if d not in dims:
            raise ConfigError(f"{opt} {d!r}: unknown dimension; allowed: {', '.join(dims)}")
    if x == y:
        raise ConfigError(f"--x and --y are both {x!r}; give two different dimensions")
    ds = xr.open_zarr(store)
    chosen = parse_sel(sel or [], ds)
    coords = {d: np.asarray(g[d][...]) for d in dims}
    index = {}
    for d in dims:
        if d in (x, y):
            if len(coords[d]) < 2:
                raise ConfigError(f"{'--x' if d == x else '--y'} {d!r} has one value; a slice "
                                  "needs at least 2 per axis")  # fmt: skip
            if d in chosen:
                raise ConfigError(f"--sel {d}: {d} is an axis of the slice; do not select it")
            continue
        if d in chosen:
            index[d] = int(np.argmin(np.abs(coords[d] - chosen[d])))
        elif len(coords[d]) == 1:
            index[d] = 0
        else:
            raise ConfigError(
                f"dimension {d} has {len(coords[d])} values; pick one with --sel {d}=VALUE"
            )
    key = tuple(slice(None) if d in (x, y) else index[d] for d in dims)
    labels = np.asarray(g[var][...])[key]
    done = (np.asarray(g["done"][...]) == 1)[key]
    if dims.index(x) > dims.index(y):
        labels, done = labels.T, done.T
    if not done.all():
        raise ConfigError(
            f"the slice is not fully computed ({done.mean():.0%} done); finish `sweep run` first"
        )
    if cfg.model.kind == MULTIFIDELITY:
        raise ConfigError(
            "refine a full or averaged store: a multi-fidelity store's labels come from two "
            "models (refine its full-model or averaged twin)"
        )
    fx, fy = fine_axis(coords[x], levels), fine_axis(coords[y], levels)
    fixed = {d: float(coords[d][i]) for d, i in index.items()}
    group = group_name(x, y, fixed, coords)
    records = Records.from_config(cfg)
    batch = int(np.prod(info.chunks))
    count = {"n": 0}
    with ExitStack() as stack:
        stack.enter_context(StoreLock(store))
        replaced = check_group(store, group, x, y, fixed, coords)  # before any computing
        client = stack.enter_context(worker_client(workers, scheduler, client, cfg))

        def evaluate(ix, iy):
            pts = {d: np.full(ix.size, v) for d, v in fixed.items()}
            pts[x], pts[y] = fx[ix], fy[iy]
            count["n"] += ix.size
            out = evaluate_on_workers(client, cfg, pts, batch, records)
            return out[var]

        lab, evaluated, rounds = quadtree(labels.astype(np.uint8), levels, evaluate)
        mids = boundary_points(lab, evaluated)
        bx, by = _lattice_value(fx, mids[:, 0]), _lattice_value(fy, mids[:, 1])
        report = RefineReport(
            group, levels, labels.shape, lab.shape, labels.size, count["n"], rounds, lab,
            evaluated, fx, fy, np.stack([bx, by], axis=1), replaced=replaced,
        )  # fmt: skip
        ax, ay = dict(ds[x].attrs), dict(ds[y].attrs)
        report.wall_s = time.perf_counter() - t0
        flags = {"units": "1", "flag_values": [0, 1]}
        data = {
            "success": ((x, y), lab, {**flags, "flag_meanings": "false true", "long_name":
                        f"{var} on the refined lattice (evaluated, or filled from a quadtree "
                        "cell whose boundary has one label)"}),
            "evaluated": ((x, y), evaluated.astype(np.uint8), {**flags, "flag_meanings":
                          "filled evaluated", "long_name": "lattice point integrated (or "
                          "taken from the store)"}),
            "boundary_x": (("boundary_point",), bx, {**ax, "long_name": f"{x} of a boundary "
                           "point (midpoint of lattice neighbours that differ)"}),
            "boundary_y": (("boundary_point",), by, {**ay, "long_name": f"{y} of a boundary "
                           "point"}),
        }  # fmt: skip
        out = xr.Dataset(
            data, coords={x: (x, fx, ax), y: (y, fy, ay)}, attrs=_attrs(report, fixed, var)
        )
        write_group(store, group, out)
    return report


def _attrs(r: RefineReport, fixed: dict, var: str) -> dict:
    """The refinement group's attributes."""
    return {
        "title": f"refined boundary of {var} (`sweep refine`)",
        "levels": r.levels,
        "coarse_shape": list(r.coarse_shape),
        "fine_shape": list(r.fine_shape),
        "evaluations_new": r.evaluations,
        "evaluations_total": r.total,
        "uniform_fine_points": r.fine_shape[0] * r.fine_shape[1],
        "boundary_points": len(r.boundary),
        "selection": dict(fixed),
    }
