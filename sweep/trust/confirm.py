"""The confirmation pass's results on their way into the store (``sweep.trust.multifidelity``):
buffered on the client and committed chunk by chunk, each commit fenced by the run's epoch."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..engine.records import Records
from ..store import Grid, check_region, open_group, quiet_zarr, write_chunk_fenced

#: decided_by's flag of a point the full model decided, and the fill of an undecided one
FULL, UNSET = 1, 255


def flat_to_chunks(grid: Grid, idx: np.ndarray):
    """Group flat grid indices by chunk: yields (chunk, region, local multi-index tuple, sel)
    where ``sel`` picks the entries of ``idx`` in that chunk."""
    coords = np.unravel_index(idx, grid.shape)
    chunks = np.asarray(grid.chunks)
    block = np.stack([c // s for c, s in zip(coords, chunks, strict=True)])
    cid = np.ravel_multi_index(tuple(block), grid.blocks)
    order = np.argsort(cid, kind="stable")
    cid_sorted = cid[order]
    starts = np.flatnonzero(np.r_[True, cid_sorted[1:] != cid_sorted[:-1]])
    ends = np.r_[starts[1:], len(order)]
    for a, b in zip(starts, ends, strict=True):
        sel = order[a:b]
        c = int(cid_sorted[a])
        region = grid.region(c)
        local = tuple(coords[d][sel] - region[d].start for d in range(len(grid.shape)))
        yield c, region, local, sel


class Commits:
    """The full pass's results on their way into the store: buffered on the client, committed
    chunk by chunk (``flush``), each commit fenced by the run's epoch."""

    def __init__(self, store: Path, grid: Grid, records: Records, epoch: str, decided):
        self.store, self.grid, self.records, self.epoch = store, grid, records, epoch
        self.decided = decided  # the store's decided_by, kept up to date by the commits
        self.idx: list[np.ndarray] = []
        self.values: list[dict[str, np.ndarray]] = []
        self.seconds = 0.0
        self.commits = 0

    def add(self, idx: np.ndarray, metrics: dict[str, np.ndarray]) -> None:
        self.idx.append(np.asarray(idx))
        self.values.append(metrics)

    def flush(self, final=None) -> set[int]:
        """Commit every buffered result: per touched chunk, its metric blocks with the full
        values at those points and ``decided_by`` = full there (renamed last); returns the
        chunks committed.

        ``final``: ``final(region) -> blocks`` of the chunk's final commit (its final
        ``decided_by``, ``done``, ...), written in the same commit, ``done`` last: the last
        results and the end of the pass in one write per chunk.
        """
        if not self.idx:
            return set()
        t = time.perf_counter()
        idx = np.concatenate(self.idx)
        vals = {k: np.concatenate([v[k] for v in self.values]) for k in self.values[0]}
        g = open_group(self.store)
        grid = self.grid
        done: set[int] = set()
        for chunk, region, local, sel in flat_to_chunks(grid, idx):
            blocks: dict[str, np.ndarray] = {}
            with quiet_zarr():
                for m in self.records.metrics:
                    block = np.array(g[m.name][region])
                    block[local] = np.asarray(vals[m.name][sel]).astype(m.dtype)
                    blocks[m.name] = block
                decided = np.array(self.decided[region], dtype=np.uint8)
                decided[local] = FULL
                blocks["decided_by"] = decided
                last = "decided_by"
                if final is not None:
                    blocks.update(final(region))
                    decided, last = blocks["decided_by"], "done"
                write_chunk_fenced(
                    self.store, grid.block_index(chunk), region, blocks, self.epoch,
                    last=last, check=check_region,
                )  # fmt: skip
            self.decided[region] = decided
            self.commits += 1
            done.add(chunk)
        self.idx.clear()
        self.values.clear()
        self.seconds += time.perf_counter() - t
        return done


__all__ = ["FULL", "UNSET", "Commits", "flat_to_chunks"]
