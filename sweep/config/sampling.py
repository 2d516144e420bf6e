"""[sampling]: basin stability by sampling initial states (as bSTAB and pyBasin estimate it):
``n`` states drawn in a region of (E0, P0, Delta0), each a ``{start, stop}`` range, by
``kind`` "random" (Philox, keyed by ``seed``) or "sobol" (scrambled Sobol' points of
scipy.stats.qmc, scrambled by ``seed``); the gains and every other dimension stay grid axes.
The draws depend on (kind, n, seed, region) only: sample k is the same state for any
chunking, worker count or resume."""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import model_validator

from .dims import INITIAL_DIMS
from .fields import StrictSection, key

#: the most states a region may draw (each grid point integrates all of them)
MAX_SAMPLED = 2**20
#: the most trajectories of one chunk (grid points x states): a chunk's per-state metrics
#: are held in a worker's memory until it commits them (about 100 bytes each)
MAX_CHUNK_TRAJECTORIES = 2**22


class Region(StrictSection):
    """One initial-state dimension's range: uniform over [start, stop)."""

    start: float = key(..., doc="lower end of the range (the dimension's units), required")
    stop: float = key(..., doc="upper end of the range, > start, required")

    @model_validator(mode="after")
    def _ordered(self):
        if not self.stop > self.start:
            raise ValueError(f"stop = {self.stop:g} must be > start = {self.start:g}")
        return self


class SamplingSection(StrictSection):
    """[sampling]: ``kind``, ``n``, ``seed`` and the region (E0, P0, Delta0 ranges)."""

    kind: Literal["random", "sobol"] = key(
        "random",
        doc="how the states are drawn: random (uniform, counter-based Philox) or sobol "
        "(scrambled Sobol' points, scipy.stats.qmc; n a power of 2)",
    )
    n: int = key(
        256, ge=1, le=MAX_SAMPLED, doc="initial states drawn (the same at every grid point)"
    )
    seed: int = key(0, ge=0, lt=2**32, doc="seed of the draws (random) or of Sobol' scrambling")
    E0: Region | None = key(None, doc="range of E0 (rad2 s-2, > 0) sampled; left out: a grid axis")
    P0: Region | None = key(
        None, doc="range of P0 (1, within [-1, 1]) sampled; left out: a grid axis"
    )
    Delta0: Region | None = key(None, doc="range of Delta0 (rad) sampled; left out: a grid axis")

    @model_validator(mode="after")
    def _region(self):
        if not self.dims:
            raise ValueError("give at least one of E0, P0, Delta0 as {start, stop}")
        for name in self.dims:
            r = getattr(self, name)
            _, _, lo, hi, rule = INITIAL_DIMS[name]
            if r.start < lo or r.stop > hi or (name == "E0" and r.start <= 0):
                raise ValueError(
                    f"{name} = {{start = {r.start:g}, stop = {r.stop:g}}} is out of range; "
                    f"allowed: {rule}"
                )
        if self.kind == "sobol" and self.n & (self.n - 1):
            raise ValueError(
                f"n = {self.n} with kind = 'sobol': n must be a power of 2 (Sobol' points "
                f"are balanced only then), e.g. {2 ** round(math.log2(self.n))}"
            )
        return self

    @property
    def dims(self) -> tuple[str, ...]:
        """The sampled dimensions, in store order."""
        return tuple(d for d in INITIAL_DIMS if getattr(self, d) is not None)

    def unit_points(self) -> np.ndarray:
        """(n, len(dims)) points in [0, 1): row k is sample k, a function of (kind, seed, k)
        only (the k-th point of the seed's Philox stream, or of its scrambled Sobol'
        sequence)."""
        d = len(self.dims)
        if self.kind == "random":
            gen = np.random.Generator(np.random.Philox(key=self.seed))
            return gen.random((self.n, d))
        from scipy.stats import qmc

        return qmc.Sobol(d, scramble=True, rng=np.random.default_rng(self.seed)).random(self.n)

    def states(self) -> dict[str, np.ndarray]:
        """{dim: (n,) float64}: the sampled states of each sampled dimension."""
        u = self.unit_points()
        out = {}
        for j, name in enumerate(self.dims):
            r = getattr(self, name)
            out[name] = r.start + u[:, j] * (r.stop - r.start)
        return out

    def region_text(self) -> str:
        """ "E0 in [8, 32), Delta0 in [0, 6.28319)"."""
        return ", ".join(
            f"{d} in [{getattr(self, d).start:g}, {getattr(self, d).stop:g})" for d in self.dims
        )

    def describe(self) -> str:
        """One line: the store's ``sampling`` attribute and `sweep status`'s."""
        region = self.region_text()
        how = {
            "sobol": "scrambled Sobol' (scipy.stats.qmc), scrambling seed",
            "random": "uniform random (Philox), seed",
        }[self.kind]
        return f"{self.n} initial states per grid point, {how} {self.seed}; {region}"


def check_sampling(cfg) -> None:
    """ValueError unless the grid leaves each sampled dimension at one value (or omits it)."""
    s = cfg.sampling
    if s is None:
        return
    entries = cfg.grid.entries()
    from .grid import grid_length

    for name in s.dims:
        if name in entries and grid_length(entries[name]) > 1:
            raise ValueError(
                f"grid.{name} sweeps {grid_length(entries[name])} values but sampling.{name} "
                f"samples it; give grid.{name} one value or drop it from the grid"
            )
    per_chunk = cfg.run.chunk_points * s.n
    if per_chunk > MAX_CHUNK_TRAJECTORIES:
        fits = max(1, MAX_CHUNK_TRAJECTORIES // s.n)
        raise ValueError(
            f"run.chunk_points = {cfg.run.chunk_points} grid points x sampling.n = {s.n} states "
            f"= {per_chunk:,} trajectories per chunk, more than {MAX_CHUNK_TRAJECTORIES:,} (a "
            f"chunk's per-state metrics are held in memory); set run.chunk_points <= {fits}"
        )
    if cfg.model.kind == "multifidelity":
        raise ValueError(
            "sampling is not available for model.kind = 'multifidelity'; use 'full' or 'averaged'"
        )
