"""The uncertain sweep (a config with [uncertainty]): each grid point integrated for
``uncertainty.samples`` rigs drawn around the nominal one (``sweep.engine.lanes``).

Its store holds, per grid point, the aggregates of ``sweep.engine.lanes.AGGREGATES``
(success_prob with its 95 % Wilson interval success_lo, success_hi; t_reach_mean and
t_reach_std over the samples that reached; coil_energy_mean) and, with ``keep_samples``,
every metric per sample on a trailing ``sample`` dimension held whole in every chunk. The
chunk task is the nominal sweep's (``evaluate_points`` reduces the sampled lanes); `sweep
status` gives the success probability with its pooled Wilson interval.
"""

from __future__ import annotations

from functools import partial

import numpy as np

from ..config import Config
from ..engine.lanes import AGGREGATES, wilson
from ..engine.products import Product, register_product
from ..engine.records import Records
from ..engine.tasks import compute_chunk
from ..store import SAMPLE, SAMPLE_ATTRS, Layout, StoreVar

NAME = "uncertain"


def layout(cfg: Config, records: Records) -> Layout:
    """The layout of an uncertain sweep: the AGGREGATES, then (``keep_samples``) every
    metric record kept per sample on the trailing ``sample`` dimension."""
    unc = cfg.uncertainty
    kept = tuple(StoreVar.per_sample(m) for m in records.metrics) if unc.keep_samples else ()
    per_sample = tuple(m.name for m in kept)
    attrs = {"samples": unc.samples, "seed": str(unc.seed)}
    return Layout(
        (*AGGREGATES, *kept),
        attrs=attrs,
        trailing={SAMPLE: (unc.samples, dict(SAMPLE_ATTRS))} if per_sample else {},
        trailing_of={v: (SAMPLE,) for v in per_sample},
    )


def success_line(values: np.ndarray, attrs) -> str:
    """The `sweep status` line of the mean success probability over the done points, with
    the pooled 95 % Wilson interval of all their sampled rigs."""
    n_done = values.size
    n_samples = int(attrs.get("samples", 1))
    frac = float(np.mean(values))
    lo, hi = wilson(round(frac * n_done * n_samples), n_done * n_samples)
    return (
        f"success_prob     {100 * frac:.1f} % mean over done points ({n_samples} sampled "
        f"rigs each; pooled 95 % Wilson interval [{100 * lo:.1f}, {100 * hi:.1f}] %)"
    )


#: `sweep run` of a config with [uncertainty]
PRODUCT = register_product(
    Product(
        NAME,
        "sweep run",
        partial(compute_chunk, layout=layout),
        layout,
        claims=lambda cfg: cfg.uncertainty is not None and cfg.sampling is None,
        verdict="success_prob",
        success_line=success_line,
    )
)
