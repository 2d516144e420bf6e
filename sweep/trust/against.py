"""`--against`: two maps of one grid compared point by point (``sweep status`` and ``sweep
plot``).

Two forms:

- ``STORE_A --against STORE_B``: the two stores' success (``success_prob`` of an uncertain
  store) on their common grid. ``--sel DIM=VALUE`` applies to each store that has DIM. After
  the selection the dimensions of several values must be the same on both sides, with the
  same coordinates; the verdict (control law and target, success thresholds, t_end) and the
  law's gains at their fixed values (``[control]`` or one grid value) must agree. A
  dimension of several values that only A has (a realism setting, a spread) gives one
  comparison per value (``sweep status``) or must be selected (``sweep plot``).
- ``STORE --against DIM=VALUE``: the same store at other values of a swept setting against
  the reference value DIM = VALUE (an exact coordinate): one comparison per other value
  (``sweep status``), or the value ``--sel DIM=...`` picks (``sweep plot``; a DIM of two
  values needs no --sel).

Anything that does not align is refused with one line naming the difference. The statistics
are ``sweep.trust.paired``'s.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..config import ConfigError
from ..store.dataset import open_store, parse_sel
from .paired import PairedDifference, paired_difference

__all__ = ["Comparison", "Side", "against_table", "comparisons", "verdict_settings"]

#: relative tolerance of two coordinate values that are the same grid value
COORD_RTOL = 1e-9


@dataclass
class Side:
    """One side of a comparison: the store's values (``values``: dims of several values;
    NaN where not done), the variable, the samples behind each value (1: labels), and what
    it is (``name``: the store; ``fixed``: the dimensions held at one value)."""

    name: str
    var: str
    samples: int
    values: object  # xarray.DataArray
    fixed: dict[str, float] = field(default_factory=dict)
    study: str = ""

    def label(self) -> str:
        at = ", ".join(f"{d} = {_num(v)}" for d, v in self.fixed.items())
        return f"{self.name}" + (f" at {at}" if at else "")


@dataclass
class Comparison:
    a: Side
    b: Side
    result: PairedDifference


def _num(v: float) -> str:
    return f"{float(v):.6g}"


def _config(ds) -> dict:
    text = ds.attrs.get("config", "")
    return tomllib.loads(text) if text else {}


def _var(ds) -> str:
    return "success_prob" if "success_prob" in ds.data_vars else "success"


def _samples(ds) -> int:
    return int(ds.attrs.get("samples", 1)) if "success_prob" in ds.data_vars else 1


def _values(ds, name: str = "store"):
    if _var(ds) not in ds.data_vars:
        raise ConfigError(
            f"--against: {name} has neither success nor success_prob (variables: "
            f"{', '.join(list(ds.data_vars)[:6])}); compare the stores of sweep run"
        )
    v = ds[_var(ds)].astype("float64")
    return v.where(ds["done"] == 1)


def verdict_settings(ds, fixed: dict[str, float]) -> dict[str, object]:
    """What a success label means at a point beyond its grid coordinates: the law and its
    target, the success thresholds, t_end, and the law's gains held at one value (the
    ``fixed`` value of a selected dimension, else ``[control]``)."""
    import kernels as K

    cfg = _config(ds)
    control = cfg.get("control", {})
    law = control.get("law", ds.attrs.get("control_law"))
    out: dict[str, object] = {"control.law": law, "control.target": control.get("target")}
    for k, v in cfg.get("success", {}).items():
        out[f"success.{k}"] = v
    out["integrator.t_end"] = cfg.get("integrator", {}).get("t_end", ds.attrs.get("t_end"))
    gains = K.LAWS[law].gains if law in K.LAWS else ()
    for g in gains:
        name = g.name
        if name in ds.dims and ds.sizes[name] > 1 and name not in fixed:
            continue  # a dimension of the map, compared point by point
        value = fixed.get(name, control.get(name, g.default))
        if name in ds.dims and ds.sizes[name] == 1 and name not in fixed:
            value = float(ds[name].values[0])
        out[f"gain {name}"] = None if value is None else float(value)
    return out


def _select(ds, sel: dict[str, float]):
    """``ds`` at the nearest coordinate of each selected dimension it has; returns (ds with
    those dims squeezed, the values taken)."""
    mine = {d: v for d, v in sel.items() if d in ds.dims}
    taken = {}
    for d, v in mine.items():
        coord = np.asarray(ds[d].values, np.float64)
        taken[d] = float(coord[np.argmin(np.abs(coord - v))])
    if taken:
        ds = ds.sel({d: taken[d] for d in taken})
    for d in list(ds.dims):
        if ds.sizes[d] == 1 and d in ds.coords:
            taken.setdefault(d, float(ds[d].values[0]))
            ds = ds.isel({d: 0})
    return ds, taken


def _parse_sel_any(items: list[str], stores: list) -> dict[str, float]:
    """--sel items of either store (each must name a dimension of at least one)."""
    out: dict[str, float] = {}
    for item in items:
        dim = item.partition("=")[0].strip()
        owner = next((ds for ds in stores if dim in ds.dims), stores[0])
        out.update(parse_sel([item], owner))
    return out


def _study(ds) -> str:
    """What a store's study is: the model, its uncertainty and realism (or the nominal rig
    and the ideal controller)."""
    parts = [f"{ds.attrs.get('model', '?')} model"]
    for key, off in (("uncertainty", "nominal rig"), ("realism", "ideal controller")):
        parts.append(f"{key}: {ds.attrs[key]}" if ds.attrs.get(key) else off)
    return "; ".join(parts)


def _check_aligned(a, b, name_a: str, name_b: str) -> None:
    """Refuse two selected datasets whose dimensions of several values differ (names, sizes
    or coordinate values), naming the first difference."""
    da = {d: a.sizes[d] for d in a.dims if d != "sample"}
    db = {d: b.sizes[d] for d in b.dims if d != "sample"}
    for d in da:
        if d not in db:
            raise ConfigError(
                f"--against: {d} ({da[d]} values) is a dimension of {name_a} only; pick one "
                f"value with --sel {d}=VALUE"
            )
    for d in db:
        if d not in da:
            raise ConfigError(
                f"--against: {d} ({db[d]} values) is a dimension of {name_b} only; pick one "
                f"value with --sel {d}=VALUE"
            )
    if list(da) != list(db):
        raise ConfigError(
            f"--against: the grids' dimensions are in another order ({', '.join(da)} in "
            f"{name_a}, {', '.join(db)} in {name_b})"
        )
    for d in da:
        ca = np.asarray(a[d].values, np.float64)
        cb = np.asarray(b[d].values, np.float64)
        same = ca.shape == cb.shape and np.allclose(ca, cb, rtol=COORD_RTOL, atol=1e-12)
        if not same:
            raise ConfigError(
                f"--against: the grids do not align in {d}: {name_a} has {_coords(ca)}, "
                f"{name_b} has {_coords(cb)}; a paired difference needs the same points"
            )


def _coords(c: np.ndarray) -> str:
    if c.size <= 4:
        return "[" + ", ".join(_num(v) for v in c) + "]"
    return f"{c.size} values {_num(c[0])} .. {_num(c[-1])}"


def _check_settings(a, fa, b, fb, name_a: str, name_b: str) -> None:
    sa, sb = verdict_settings(a, fa), verdict_settings(b, fb)
    for k in sorted(set(sa) | set(sb)):
        va, vb = sa.get(k), sb.get(k)
        same = va == vb
        if isinstance(va, float) and isinstance(vb, float):
            same = math.isclose(va, vb, rel_tol=COORD_RTOL, abs_tol=1e-12)
        if not same:
            raise ConfigError(
                f"--against: the stores differ in {k} ({name_a}: {va}, {name_b}: {vb}); a "
                "paired difference needs the same verdict and gains (select them with --sel)"
            )


def _side(ds, name: str, fixed: dict[str, float], study: str) -> Side:
    for d, v in fixed.items():  # a swept setting held at one value says which
        study = study.replace(f"{d} swept ", f"{d} = {_num(v)} ")
    return Side(name, _var(ds), _samples(ds), _values(ds, name), dict(fixed), study)


def _compare(a: Side, b: Side) -> Comparison:
    va = np.asarray(a.values.values, np.float64)
    vb = np.asarray(b.values.transpose(*a.values.dims).values, np.float64)
    return Comparison(a, b, paired_difference(va, a.samples, vb, b.samples))


def _is_setting(against: str) -> bool:
    return "=" in against and not Path(against).exists()


def comparisons(store: str, against: str, sel_items: list[str], *, one: bool = False):
    """comparisons(store, against, sel_items, one=False) -> [Comparison]: A (``store``, at
    each value of the dimension it alone sweeps) against B (``against``: a store, or
    DIM=VALUE of the same store). ``one``: exactly one comparison (a figure): a dimension
    that would give several must be selected.

    Raises
    ------
    ConfigError
        What does not align, naming the dimension, coordinate or setting.
    """
    ds_a = open_store(store)
    name_a = Path(store).name
    if _is_setting(against):
        dim, _, raw = against.partition("=")
        dim = dim.strip()
        if dim not in ds_a.dims:
            raise ConfigError(
                f"--against {against!r}: {dim!r} is neither a store nor a dimension of "
                f"{name_a}; give STORE or DIM=VALUE of a swept setting"
            )
        try:
            ref = float(raw)
        except ValueError:
            raise ConfigError(f"--against {against!r}: {raw.strip()!r} is not a number") from None
        coord = np.asarray(ds_a[dim].values, np.float64)
        hit = np.flatnonzero(np.isclose(coord, ref, rtol=COORD_RTOL, atol=1e-12))
        if hit.size == 0:
            raise ConfigError(
                f"--against {against!r}: {dim} has no value {raw.strip()} in {name_a}; its "
                f"values: {', '.join(_num(v) for v in coord)}"
            )
        ds_b, ds_list, name_b = ds_a.isel({dim: int(hit[0])}), [ds_a], name_a
        sel = _parse_sel_any(sel_items, ds_list)
        others = [float(v) for i, v in enumerate(coord) if i != hit[0]]
        if dim in sel:
            others = [float(coord[np.argmin(np.abs(coord - sel.pop(dim)))])]
        if one and len(others) > 1:
            raise ConfigError(
                f"--against {against!r}: {dim} has {len(others)} other values; pick the one to "
                f"draw with --sel {dim}=VALUE"
            )
        b, fb = _select(ds_b, sel)
        fb = {dim: float(coord[hit[0]]), **fb}
        side_b = _side(b, name_b, fb, _study(ds_a))
        out = []
        for v in others:
            a, fa = _select(ds_a, {**sel, dim: v})
            _check_aligned(a, b, f"{name_a} ({dim} = {_num(v)})", f"{name_b} ({against})")
            out.append(_compare(_side(a, name_a, fa, _study(ds_a)), side_b))
        return out
    ds_b = open_store(against)
    name_b = Path(against).name
    if name_b == name_a:
        name_a, name_b = str(store), str(against)
    sel = _parse_sel_any(sel_items, [ds_a, ds_b])
    b, fb = _select(ds_b, sel)
    a0, fa0 = _select(ds_a, sel)
    extra = [d for d in a0.dims if d not in b.dims and d != "sample"]
    if len(extra) > 1 or (extra and one):
        d = extra[0]
        raise ConfigError(
            f"--against: {d} ({a0.sizes[d]} values) is a dimension of {name_a} only; pick "
            f"one value with --sel {d}=VALUE"
        )
    rows = [{}] if not extra else [{extra[0]: float(v)} for v in a0[extra[0]].values]
    out = []
    for extra_sel in rows:
        a, fa = _select(a0, extra_sel) if extra_sel else (a0, {})
        fa = {**fa0, **fa}
        _check_aligned(a, b, name_a, name_b)
        _check_settings(ds_a, fa, ds_b, fb, name_a, name_b)
        out.append(_compare(_side(a, name_a, fa, _study(ds_a)), _side(b, name_b, fb, _study(ds_b))))
    return out


def _pts(x: float) -> str:
    return f"{100 * x:+.1f}"


def against_table(comps: list[Comparison]) -> str:
    """The `sweep status --against` text: what each side is, then one row per comparison:
    the shares, A - B in percentage points with its paired 95 % interval, lost and gained."""
    first = comps[0]
    b = first.b
    lines = [
        f"B: {b.label()} ({b.var}; {b.study})",
        f"A: {first.a.name} ({first.a.var}; {first.a.study})",
        "paired difference A - B over the points done on both, percentage points; "
        f"95 % interval: {first.result.method}",
        "lost: points where A is below B (labels: B succeeded, A did not); gained: above",
        "",
        f"{'A at':<28} {'points':>6} {'A %':>6} {'B %':>6} {'A - B':>6} "
        f"{'95 % interval':>16} {'lost':>5} {'gained':>6}",
    ]
    for c in comps:
        r = c.result
        at = ", ".join(f"{d} = {_num(v)}" for d, v in c.a.fixed.items() if c.b.fixed.get(d) != v)
        at = at or ", ".join(f"{d} = {_num(v)}" for d, v in c.a.fixed.items()) or "(the store)"
        interval = f"[{_pts(r.lo)}, {_pts(r.hi)}]"
        lines.append(
            f"{at:<28} {r.n:>6} {100 * r.share_a:>6.1f} {100 * r.share_b:>6.1f} "
            f"{_pts(r.diff):>6} {interval:>16} {r.lost:>5} {r.gained:>6}"
        )
    return "\n".join(lines) + "\n"
