"""What a store holds besides its coordinates: the data variables of a product (``Layout``),
the ``done`` mask, trailing dimensions, and the annotations the trust tools add."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import kernels as K

from .grid import Grid

#: the variable that marks computed points (not a metric)
DONE = "done"


DONE_ATTRS = {
    "units": "1",
    "long_name": "point computed",
    "flag_values": [0, 1],
    "flag_meanings": "not_computed computed",
}


#: the trailing dimension of a metric kept per sampled rig ([uncertainty] keep_samples)
SAMPLE = "sample"


SAMPLE_ATTRS = {"units": "1", "long_name": "index of the sampled rig at each grid point"}


#: variables and groups the trust tools add to a finished store (``sweep certify``,
#: ``sweep refine``): not part of a run's layout, kept when a run resumes
ANNOTATIONS = ("certified", "t_reach_shift", "refine")


@dataclass(frozen=True)
class StoreVar:
    """A store variable that is not a kernels metric record (the store reads name, dtype,
    fill_value, declare_fill, attrs), or a metric kept per sample (``sample``: the variable
    has a trailing ``sample`` dimension)."""

    name: str
    dtype: str
    fill_value: float | int
    units: str
    long_name: str
    extra: dict[str, Any] = field(default_factory=dict)
    declare_fill: bool = True
    flags: tuple[tuple[int, str], ...] = ()
    sample: bool = False

    @property
    def attrs(self) -> dict[str, Any]:
        return {**K.cf_attrs(self.units, self.long_name, self.flags), **self.extra}

    @classmethod
    def per_sample(cls, m: K.Metric) -> StoreVar:
        """The metric record ``m`` kept for every sample."""
        return cls(
            m.name, m.dtype, m.fill_value, m.units, m.long_name,
            {"coordinates_note": "one value per sampled rig (dimension sample)"},
            m.declare_fill, m.flags, sample=True,
        )  # fmt: skip


@dataclass(frozen=True, eq=False)
class Layout:
    """What one kind of store holds besides its coordinates: a `sweep run` of each model kind,
    a `sweep compare`.

    Parameters
    ----------
    metrics : tuple of kernels.Metric
        The metric records, one data variable each (their dtype, attributes, fill).
    extra : dict of str to (str, dict, object)
        Further data variables: {name: (dtype, CF attributes, declared fill value or None)}.
    attrs : dict
        Global attributes added to (or replacing) those of ``global_attrs``.
    later : str, optional
        The extra variable a later pass completes (the multi-fidelity full pass's
        ``decided_by``): a chunk whose first pass is committed while ``later`` is missing or
        holds its fill value is *staged*, not damaged (``sweep.store.integrity``).
    program : str
        The command that creates such stores (the ``history`` attribute).
    """

    metrics: tuple[K.Metric, ...]
    extra: Mapping[str, tuple[str, dict[str, Any], Any]] = field(default_factory=dict)
    attrs: Mapping[str, Any] = field(default_factory=dict)
    later: str | None = None
    program: str = "sweep run"
    trailing: Mapping[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)
    trailing_of: Mapping[str, tuple[str, ...]] = field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        """The data variables in store order, ``done`` excluded."""
        return (*(m.name for m in self.metrics), *self.extra)

    def var_dims(self, name: str, grid: Grid) -> tuple[str, ...]:
        """The dimensions of variable ``name``: the grid's, then its trailing ones."""
        return (*grid.dims, *self.trailing_of.get(name, ()))

    def var_shape(self, name: str, grid: Grid) -> tuple[int, ...]:
        """The shape of variable ``name``: the grid's, then its trailing sizes."""
        return (*grid.shape, *self.trailing_shapes().get(name, ()))

    def trailing_shapes(self) -> dict[str, tuple[int, ...]]:
        """{variable: sizes of its trailing dimensions} of the variables that have any."""
        return {v: tuple(self.trailing[d][0] for d in ds) for v, ds in self.trailing_of.items()}

    def specs(self) -> dict[str, tuple[str, dict[str, Any], Any]]:
        """{name: (dtype, CF attributes, declared fill or None)} of every data variable, in
        store order, ``done`` last."""
        out = {m.name: (m.dtype, dict(m.attrs), m.fill_value if m.declare_fill else None)
               for m in self.metrics}  # fmt: skip
        out.update({k: (dt, dict(at), fill) for k, (dt, at, fill) in self.extra.items()})
        out[DONE] = ("uint8", dict(DONE_ATTRS), None)
        return out

    @property
    def bytes_per_point(self) -> int:
        """Uncompressed bytes one grid point takes in the store (every variable, each value
        of its trailing dimensions)."""
        per = {v: int(np.prod(s)) for v, s in self.trailing_shapes().items()}
        return sum(np.dtype(dt).itemsize * per.get(v, 1) for v, (dt, _, _) in self.specs().items())


def verified_variables(attrs: Mapping[str, Any], members=()) -> tuple[tuple[str, ...], str | None]:
    """verified_variables(attrs) -> (the data variables a store's chunks must hold, ``done``
    excluded; the variable a later pass completes, or None), from its global attributes."""
    names = [v for v in attrs.get("metrics", members) if v != DONE]
    names += [v for v in attrs.get("extra_variables", []) if v not in names]
    return tuple(names), attrs.get("later_variable")


def variables(metrics: tuple[K.Metric, ...] | None = None) -> dict[str, tuple[str, dict]]:
    """variables(metrics=None) -> the store's data variables in store order.

    Parameters
    ----------
    metrics : tuple of kernels.Metric, optional
        The records of the store's variables (metric records, or sweep.engine.lanes.StoreVar for
        an uncertain sweep: ``sweep.engine.lanes.store_vars``). Default: every registered metric
        (kernels.METRICS).

    Returns
    -------
    dict of str to (str, dict)
        {name: (dtype, CF attributes)}: one per record, then ``done``.
    """
    metrics = tuple(K.METRICS.values()) if metrics is None else metrics
    out = {m.name: (m.dtype, m.attrs) for m in metrics}
    out[DONE] = ("uint8", dict(DONE_ATTRS))
    return out
