"""The sweep grid and its chunks: one chunk = one zarr chunk block = one task.

A grid is the outer product of the coordinate arrays of ``Config.grid_coords()`` (dimensions
E0, P0, Delta0, i0, eta, then extras, in this order). It is split into blocks of a regular
chunk shape that is the zarr chunk shape of every variable of the store, so a task writes
whole zarr chunks and no two tasks ever touch the same chunk file.

Chunk shape: the trailing dimensions are filled first (whole), up to ``chunk_points``
points; the first dimension that does not fit whole is split into the fewest blocks that
respect the budget, made as even as possible (9 values with room for 7 give blocks of 5 and
4, not 7 and 2), so the padded edge chunks waste little work; the leading dimensions get 1.
Every chunk is integrated as a batch of ``capacity`` points (the product of the chunk shape),
edge chunks padded, so each worker compiles the kernel for one batch shape.

Workers: a grid that would make fewer chunks than there are workers (a grid smaller than
``chunk_points`` made one chunk and left a worker idle) is split with a budget of
ceil(points / workers) per chunk instead (floor(points / workers) where the shape needs it),
by the same rule, so there are at least as many chunks as workers and each is still one
aligned zarr chunk block. The layout of a new store
therefore depends on the shape, ``chunk_points`` and the number of workers; a store keeps the
layout it was created with (a resumed run adopts it, ``Grid.with_chunks``), since the values
never depend on the layout.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

import numpy as np


def chunk_shape_for(shape: tuple[int, ...], chunk_points: int, workers: int = 1) -> tuple[int, ...]:
    """chunk_shape_for(shape, chunk_points, workers=1) -> per-dimension chunk sizes.

    Parameters
    ----------
    shape : tuple of int
        The grid's shape (every size >= 1).
    chunk_points : int
        Points per chunk at most (>= 1).
    workers : int
        Workers that should all get a chunk (>= 1): when ``chunk_points`` would make fewer
        chunks than that, the budget becomes ceil(points / workers), or floor(points /
        workers) where ceil still makes too few.

    Returns
    -------
    tuple of int
        Their product is <= chunk_points (and >= 1); trailing dimensions are filled first and
        the first dimension that does not fit whole is split into even blocks; at least
        min(workers, points) chunks.

    Raises
    ------
    ValueError
        chunk_points < 1, workers < 1 or an empty dimension.
    """
    if chunk_points < 1:
        raise ValueError(f"chunk_points = {chunk_points!r}: must be >= 1")
    if workers < 1:
        raise ValueError(f"workers = {workers!r}: must be >= 1")
    if any(n < 1 for n in shape):
        raise ValueError(f"grid shape {shape}: every dimension needs at least one value")
    sizes = _fill(shape, chunk_points)
    if _count(shape, sizes) < workers:
        # ceil(points / workers) per chunk splits evenly where the shape allows (7 points on 2
        # workers: 4 + 3); floor(points / workers) always makes >= points / budget >= workers
        # chunks. Both are below chunk_points here (it made fewer chunks than workers).
        size = math.prod(shape)
        sizes = _fill(shape, -(-size // workers))
        if _count(shape, sizes) < workers:
            sizes = _fill(shape, max(1, size // workers))
    return sizes


def _count(shape: tuple[int, ...], sizes: tuple[int, ...]) -> int:
    return math.prod(math.ceil(n / c) for n, c in zip(shape, sizes, strict=True))


def _fill(shape: tuple[int, ...], chunk_points: int) -> tuple[int, ...]:
    """The layout rule: trailing dimensions whole, the first that does not fit split evenly."""
    sizes = [1] * len(shape)
    room = chunk_points
    for d in reversed(range(len(shape))):
        n = shape[d]
        if n <= room:
            sizes[d] = n
        else:
            n_blocks = math.ceil(n / room)
            sizes[d] = math.ceil(n / n_blocks)
        room //= sizes[d]
    return tuple(sizes)


@dataclass(frozen=True, eq=False)
class Grid:
    """Grid(coords, chunks): the labeled grid of a sweep and its chunk layout.

    Parameters
    ----------
    coords : mapping of str to numpy.ndarray
        {dim: float64 values} in store order.
    chunks : tuple of int
        The chunk (zarr) shape, one size per dimension, each in 1..len(values).

    Chunks are numbered 0..n_chunks-1 in C order over the block grid.

    Raises
    ------
    ValueError
        A chunk size out of range or of the wrong count.
    """

    coords: Mapping[str, np.ndarray]
    chunks: tuple[int, ...]

    def __post_init__(self):
        if len(self.chunks) != len(self.coords):
            raise ValueError(f"chunks {self.chunks} must have one size per dimension {self.dims}")
        for d, c, n in zip(self.dims, self.chunks, self.shape, strict=True):
            if not 1 <= c <= n:
                raise ValueError(f"chunk size {c} of dimension {d} must be in 1..{n}")

    @classmethod
    def from_coords(
        cls, coords: Mapping[str, np.ndarray], chunk_points: int, workers: int = 1
    ) -> Grid:
        """Grid.from_coords(coords, chunk_points, workers=1) -> Grid with
        chunk_shape_for(shape, chunk_points, workers) chunks."""
        coords = {k: np.asarray(v, np.float64).reshape(-1) for k, v in coords.items()}
        shape = tuple(len(v) for v in coords.values())
        return cls(coords, chunk_shape_for(shape, chunk_points, workers))

    @classmethod
    def from_config(cls, cfg, workers: int = 1) -> Grid:
        """Grid.from_config(cfg, workers=1) -> the grid of cfg.grid_coords() split by
        run.chunk_points, into at least ``workers`` chunks where the grid has the points."""
        return cls.from_coords(cfg.grid_coords(), cfg.run.chunk_points, workers)

    def with_chunks(self, chunks: tuple[int, ...]) -> Grid:
        """with_chunks(chunks) -> this grid with another chunk layout (a store's own).

        Raises
        ------
        ValueError
            A chunk size out of range or of the wrong count.
        """
        return Grid(self.coords, tuple(int(c) for c in chunks))

    # -- shape ----------------------------------------------------------------------------
    @property
    def dims(self) -> tuple[str, ...]:
        return tuple(self.coords)

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.coords.values())

    @property
    def size(self) -> int:
        """Number of grid points."""
        return math.prod(self.shape)

    @property
    def capacity(self) -> int:
        """Points per (padded) chunk batch: the product of the chunk shape."""
        return math.prod(self.chunks)

    @property
    def blocks(self) -> tuple[int, ...]:
        """Number of chunk blocks along each dimension."""
        return tuple(math.ceil(n / c) for n, c in zip(self.shape, self.chunks, strict=True))

    @property
    def n_chunks(self) -> int:
        return math.prod(self.blocks)

    # -- chunks ---------------------------------------------------------------------------
    def chunk_ids(self) -> range:
        return range(self.n_chunks)

    def block_index(self, chunk: int) -> tuple[int, ...]:
        """Block coordinates of chunk number ``chunk`` (C order)."""
        if not 0 <= chunk < self.n_chunks:
            raise IndexError(f"chunk {chunk} out of range 0..{self.n_chunks - 1}")
        return tuple(int(i) for i in np.unravel_index(chunk, self.blocks))

    def region(self, chunk: int) -> tuple[slice, ...]:
        """region(chunk) -> one slice per dimension: the chunk's block of the full grid."""
        return tuple(
            slice(i * c, min((i + 1) * c, n))
            for i, c, n in zip(self.block_index(chunk), self.chunks, self.shape, strict=True)
        )

    def region_dict(self, chunk: int) -> dict[str, slice]:
        """region(chunk) keyed by dimension name (as xarray's ``region=`` takes it)."""
        return dict(zip(self.dims, self.region(chunk), strict=True))

    def chunk_shape(self, chunk: int) -> tuple[int, ...]:
        return tuple(s.stop - s.start for s in self.region(chunk))

    def chunk_size(self, chunk: int) -> int:
        return math.prod(self.chunk_shape(chunk))

    def points(self, chunk: int) -> dict[str, np.ndarray]:
        """points(chunk) -> the chunk's points in C order.

        Returns
        -------
        dict of str to numpy.ndarray
            {dim: float64 values of shape (chunk_size(chunk),)};
            ``values.reshape(chunk_shape(chunk))`` puts a per-point result back on the block.
        """
        axes = [v[s] for v, s in zip(self.coords.values(), self.region(chunk), strict=True)]
        mesh = np.meshgrid(*axes, indexing="ij")
        return {d: m.reshape(-1) for d, m in zip(self.dims, mesh, strict=True)}

    def iter_regions(self) -> Iterator[tuple[int, tuple[slice, ...]]]:
        for chunk in self.chunk_ids():
            yield chunk, self.region(chunk)


def check_region(
    region: tuple[slice, ...], chunks: tuple[int, ...], shape: tuple[int, ...], name: str = ""
) -> None:
    """check_region(region, chunks, shape, name="") -> None if ``region`` covers exactly one
    whole zarr chunk block.

    A region aligns when along every dimension it starts on a chunk boundary and spans one
    chunk (or the rest of the array at the edge); then no two writers share a chunk file.

    Raises
    ------
    ValueError
        A misaligned region; the message says which slice it must be.
    """
    what = f" of {name}" if name else ""
    if not (len(region) == len(chunks) == len(shape)):
        raise ValueError(
            f"region{what} has {len(region)} dimensions, the array has {len(shape)} "
            f"(chunks {chunks})"
        )
    for d, (s, c, n) in enumerate(zip(region, chunks, shape, strict=True)):
        start, stop = s.start or 0, n if s.stop is None else s.stop
        if start % c or stop != min(start + c, n):
            raise ValueError(
                f"region{what} {start}:{stop} along axis {d} does not match one zarr chunk "
                f"(chunk size {c}, length {n}): it must be {start - start % c}:"
                f"{min(start - start % c + c, n)}; build regions with Grid.region() from a grid "
                "with the store's chunks"
            )
