"""Chunk bookkeeping (no integration): coverage, zarr alignment, point order."""

from __future__ import annotations

import math

import numpy as np
import pytest
import zarr
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from zarr.storage import MemoryStore

from sweep.store import Grid, check_region
from sweep.store.grid import chunk_shape_for

shapes = (
    st.lists(st.integers(1, 13), min_size=1, max_size=6)
    .map(tuple)
    .filter(lambda s: math.prod(s) <= 20_000)
)


def _grid(shape, chunk_points):
    coords = {f"d{i}": np.arange(n, dtype=np.float64) * 10**i for i, n in enumerate(shape)}
    return Grid.from_coords(coords, chunk_points)


@settings(max_examples=400, deadline=None)
@given(shape=shapes, chunk_points=st.integers(1, 5000))
def test_chunks_cover_every_point_once_and_align(shape, chunk_points):
    g = _grid(shape, chunk_points)
    assume(g.n_chunks <= 3000)  # keeps each example quick; the layout rule does not care
    c = g.chunks
    assert 1 <= g.capacity <= chunk_points
    # trailing dimensions are filled first: after the first split dimension all are whole,
    # before it all are 1
    split = [d for d in range(len(shape)) if c[d] < shape[d]]
    if split:
        last = split[-1]
        assert all(c[d] == shape[d] for d in range(last + 1, len(shape)))
        assert all(c[d] == 1 for d in range(last))
        # the split dimension uses the fewest blocks its budget allows, evenly
        room = chunk_points // math.prod(shape[last + 1 :])
        assert g.blocks[last] == math.ceil(shape[last] / room)
        assert shape[last] - (g.blocks[last] - 1) * c[last] >= c[last] - g.blocks[last] + 1
    assert g.n_chunks == math.prod(math.ceil(n / k) for n, k in zip(shape, c, strict=True))

    count = np.zeros(shape, np.int32)
    total = 0
    for chunk, region in g.iter_regions():
        check_region(region, c, shape)  # one whole zarr chunk block
        for d, s in enumerate(region):
            assert s.start == g.block_index(chunk)[d] * c[d]
        count[region] += 1
        assert g.chunk_size(chunk) == count[region].size
        total += g.chunk_size(chunk)
    assert np.all(count == 1)
    assert total == g.size


@settings(max_examples=100, deadline=None)
@given(shape=shapes, chunk_points=st.integers(1, 600))
def test_points_are_the_region_in_c_order(shape, chunk_points):
    g = _grid(shape, chunk_points)
    full = np.meshgrid(*g.coords.values(), indexing="ij")
    for chunk in (0, g.n_chunks // 2, g.n_chunks - 1):
        pts = g.points(chunk)
        region = g.region(chunk)
        for d, mesh in zip(g.dims, full, strict=True):
            np.testing.assert_array_equal(pts[d], mesh[region].reshape(-1))
            assert pts[d].dtype == np.float64


@settings(max_examples=40, deadline=None)
@given(shape=st.lists(st.integers(1, 7), min_size=1, max_size=4).map(tuple), cp=st.integers(1, 90))
def test_each_chunk_is_exactly_one_zarr_chunk(shape, cp):
    """Writing a chunk's region into a zarr array of the grid's chunks creates one chunk key."""
    g = _grid(shape, cp)
    store = MemoryStore()
    arr = zarr.create_array(store, shape=shape, chunks=g.chunks, dtype="uint8", fill_value=0)
    assert tuple(arr.cdata_shape) == g.blocks
    keys = set()
    for chunk, region in g.iter_regions():
        arr[region] = 1
        now = {k for k in store._store_dict if k != "zarr.json"}
        assert len(now - keys) == 1, f"chunk {chunk} wrote {sorted(now - keys)}"
        keys = now
    assert np.all(arr[...] == 1)


def test_uneven_split_is_balanced():
    assert chunk_shape_for((12, 11, 24, 6, 3), 4096) == (1, 6, 24, 6, 3)
    assert chunk_shape_for((9,), 7) == (5,)
    assert chunk_shape_for((5, 4), 1) == (1, 1)
    assert chunk_shape_for((5, 4), 10_000) == (5, 4)


def test_misaligned_region_is_refused_with_the_fix():
    with pytest.raises(ValueError, match=r"must be 4:8"):
        check_region((slice(5, 9),), (4,), (10,))
    with pytest.raises(ValueError, match=r"must be 8:10"):
        check_region((slice(8, 12),), (4,), (10,))
    check_region((slice(8, 10),), (4,), (10,))


@settings(max_examples=300, deadline=None)
@given(shape=shapes, chunk_points=st.integers(1, 5000), workers=st.integers(1, 16))
def test_every_worker_gets_a_chunk_and_chunks_stay_aligned(shape, chunk_points, workers):
    """Issue 8 item 8: a grid that chunk_points alone would cut into fewer chunks than there
    are workers is split further (at most ceil(points / workers) per chunk), by the same rule, so
    chunks still cover every point once and are whole zarr chunk blocks."""
    size = math.prod(shape)
    alone = Grid.from_coords(_grid(shape, chunk_points).coords, chunk_points)
    g = Grid.from_coords(alone.coords, chunk_points, workers)
    assume(g.n_chunks <= 3000)
    assert g.n_chunks >= min(workers, size)
    assert 1 <= g.capacity <= chunk_points
    if alone.n_chunks >= workers:  # enough chunks already: the layout does not change
        assert g.chunks == alone.chunks
    else:
        assert g.capacity <= -(-size // workers)
    count = np.zeros(shape, np.int32)
    for _, region in g.iter_regions():
        check_region(region, g.chunks, shape)
        count[region] += 1
    assert np.all(count == 1)


def test_a_small_grid_is_split_for_the_workers():
    # 40 points, chunk_points 4096: one chunk alone; two workers get 20 points each
    shape = (2, 1, 5, 2, 2)
    assert chunk_shape_for(shape, 4096) == shape
    assert chunk_shape_for(shape, 4096, workers=2) == (1, 1, 5, 2, 2)
    assert chunk_shape_for(shape, 4096, workers=3) == (1, 1, 3, 2, 2)  # 4 chunks of <= 13
    assert chunk_shape_for(shape, 4096, workers=64) == (1, 1, 1, 1, 1)  # one point each
    assert chunk_shape_for((7,), 4096, workers=2) == (4,)  # 4 + 3 points
    assert chunk_shape_for((5,), 4096, workers=4) == (1,)  # ceil (2) would make 3 chunks
    with pytest.raises(ValueError, match="workers"):
        chunk_shape_for(shape, 4096, workers=0)
