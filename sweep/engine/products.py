"""What a run computes: the Product protocol and its registry.

A product is one record: the store layout it writes, the chunk task a worker runs for each
chunk, an optional second pass on the client, its lines in `sweep status`, the line of an
interrupted run. The engine (``sweep.engine.execute``) knows only this record: the nominal sweep
registers here, the products of the layers above register themselves (the uncertain sweep in
``sweep.studies``, the multi-fidelity sweep and `sweep compare` in ``sweep.trust``), and
``product_for`` picks one for a config or a store. A store says which product it is by its
``product`` attribute, or by its config when it has none (stores of the first versions).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import kernels as K

from ..config import Config
from ..store import Grid, Layout
from .records import Records
from .tasks import compute_chunk, nominal_layout


@dataclass(frozen=True)
class Product:
    """What a run computes into a store.

    Parameters
    ----------
    name : str
        Registry key; a store's ``product`` attribute names it (the nominal sweep's stores
        carry none).
    command : str
        The command that makes it, for log lines and messages ("sweep run").
    task : callable
        The chunk task, run on a worker: ``task(store, cfg, grid, chunk, records, epoch) ->
        summary`` (chunk, points, trajectories, steps, success, compute_s, write_s, worker),
        committing its chunk through ``sweep.store.fencing``.
    layout : callable
        ``layout(cfg, records) -> sweep.store.Layout``.
    claims : callable, optional
        ``claims(cfg) -> bool``: a `sweep run` of cfg makes this product (at most one product
        claims a config; none: the nominal sweep).
    later : callable, optional
        The pass that runs on the client once every chunk's first pass is proven:
        ``later(client, cfg, grid, store, records, epoch, quiet) -> report`` (committing
        through ``sweep.store.fencing`` under the run's epoch, ``report.line()`` its summary);
        the layout's ``later`` variable says which chunks it has finished.
    saved : callable, optional
        ``saved(store, grid) -> str``: the line of an interrupted run.
    status : callable, optional
        ``status(group, grid, done) -> list of str``: the product's own lines in `sweep
        status`, after the progress and success lines.
    summary : callable, optional
        ``summary(store) -> str``: the whole `sweep status` text of a product whose store
        reads differently from a sweep's (`sweep compare`).
    verdict : str
        The variable that holds each point's verdict, or its probability: what `sweep
        status` and the views average ("success"; an uncertain sweep's "success_prob").
    success_line : callable, optional
        ``success_line(values, attrs) -> str``: the status line of the verdict over the done
        points (default: the share of successful points).
    """

    name: str
    command: str
    task: Callable[..., dict[str, Any]]
    layout: Callable[[Config, Records], Layout]
    claims: Callable[[Config], bool] | None = None
    later: Callable[..., Any] | None = None
    saved: Callable[[Path, Grid], str] | None = None
    status: Callable[..., Sequence[str]] | None = None
    summary: Callable[[str | Path], str] | None = None
    verdict: str = "success"
    success_line: Callable[..., str] | None = None


#: every product by name
PRODUCTS: K.Registry[Product] = K.Registry("product")


def register_product(product: Product, *, replace: bool = False) -> Product:
    """register_product(product, *, replace=False) -> product."""
    return PRODUCTS.register(product, replace=replace)


#: a `sweep run` of one model form over a grid of nominal rigs
SWEEP = register_product(Product("sweep", "sweep run", compute_chunk, nominal_layout))


def product_for(cfg: Config | None, name: str | None = None) -> Product:
    """product_for(cfg, name=None) -> the Product of a store or a run of cfg: the product
    ``name`` (a store's ``product`` attribute), else the one product that claims cfg, else
    the nominal sweep (``SWEEP``).

    Raises
    ------
    kernels.UnknownNameError
        ``name`` is no registered product (listing them).
    ValueError
        Several products claim cfg.
    """
    if name:
        return PRODUCTS[name]
    claimed = [p for p in PRODUCTS.values() if p.claims is not None and p.claims(cfg)]
    if len(claimed) > 1:
        names = ", ".join(p.name for p in claimed)
        raise ValueError(f"products {names} all claim this config; one must")
    return claimed[0] if claimed else SWEEP
