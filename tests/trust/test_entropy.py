"""Basin entropy and the uncertainty exponent (Daza et al., Sci. Rep. 6, 31416, 2016) on maps
whose values are known, and the label-map helpers (neighbours, boundary cells, periodicity)
the trust tools rest on."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sweep.trust.basins import boundary_mask, dilate, periodic_dims
from sweep.trust.entropy import LOG2, basin_entropy, uncertain_fraction, uncertainty_exponent


def _plane(n: int = 128):
    return np.meshgrid(np.arange(n), np.arange(n), indexing="ij")


def test_one_label_has_no_entropy_and_no_boundary():
    e = basin_entropy(np.ones((40, 30), int))
    assert e.S_b == 0.0
    assert math.isnan(e.S_bb) and e.n_boundary == 0
    assert math.isnan(e.alpha)
    assert all(f == 0 for f in e.fractions)


def test_random_labels_with_p_half_are_close_to_log2():
    labels = np.random.default_rng(7).integers(0, 2, (200, 200))
    e = basin_entropy(labels)
    # 25 labels per box: the entropy of a binomial share of 25 draws is log 2 - O(1/50)
    assert LOG2 - 0.04 < e.S_b <= LOG2
    assert e.n_boundary == e.n_boxes  # every box holds both labels
    assert abs(e.S_bb - e.S_b) < 1e-12
    assert e.alpha < 0.1  # every box is uncertain at every size: no scaling at all


@pytest.mark.parametrize("slope", [0.0, 0.37, 1.0, 3.1])
def test_straight_boundary_has_exponent_one_and_boundary_entropy_below_log2(slope):
    x, y = _plane()
    labels = (y < slope * (x - 64) + 63.4).astype(int) if slope < 2 else (x < y / slope + 40.3)
    e = basin_entropy(np.asarray(labels, int))
    assert abs(e.alpha - 1.0) < 0.05, e
    assert 0 < e.S_bb < LOG2 and not e.fractal
    assert 0 < e.S_b < 0.1


def test_uncertain_fraction_of_a_straight_boundary_is_eps_over_n():
    x, _ = _plane(100)
    labels = (x < 50).astype(int)
    for eps in (1, 2, 4, 8):
        assert uncertain_fraction(labels, eps) == pytest.approx(eps / 100)


def test_circle_is_smooth_and_a_fractal_set_is_not():
    x, y = _plane(256)
    circle = ((x - 128.3) ** 2 + (y - 121.7) ** 2 < 80.2**2).astype(int)
    assert abs(uncertainty_exponent(circle)[0] - 1) < 0.05
    # a boundary with structure at every scale: labels by the parity of the base-3 digits
    # of x (a Cantor-like set of stripes) have a boundary of dimension > 1 in the plane
    digits = np.zeros_like(x)
    v = x.copy()
    for _ in range(5):
        digits += (v % 3 == 1).astype(int)
        v //= 3
    cantor = (digits % 2).astype(int)
    assert uncertainty_exponent(cantor)[0] < 0.8


def test_missing_cells_leave_their_boxes_out():
    labels = np.zeros((20, 20), int)
    labels[:, 10:] = 1
    missing = np.zeros_like(labels, bool)
    missing[:, 8:12] = True  # the boxes across the boundary (columns 8-11) lack labels
    e = basin_entropy(labels, box=4, missing=missing)
    assert e.n_boundary == 0 and e.S_b == 0.0
    assert e.n_boxes == 5 * 5 - 5
    assert basin_entropy(labels, box=4).n_boundary == 5


def test_three_dimensional_map_boxes_every_varying_axis():
    labels = np.zeros((10, 1, 10, 10), int)
    labels[..., 5:] = 1
    e = basin_entropy(labels, box=5)
    assert e.box == (5, 1, 5, 5) and e.n_boxes == 8 and e.n_boundary == 0
    e = basin_entropy(labels, box=4)
    assert e.n_boxes == 8 and e.n_boundary == 4


def test_box_must_hold_two_cells():
    with pytest.raises(ValueError, match="box = 1"):
        basin_entropy(np.zeros((4, 4), int), box=1)


def test_boundary_cells_and_dilation_with_a_periodic_axis():
    labels = np.array([[0, 0, 1, 1, 0, 0]])
    b = boundary_mask(labels, axes=(1,))
    assert b.tolist() == [[False, True, True, True, True, False]]
    wrapped = np.array([[1, 0, 0, 0, 0, 0]])
    assert boundary_mask(wrapped, (1,), periodic=(1,)).tolist() == [[1, 1, 0, 0, 0, 1]]
    assert boundary_mask(wrapped, (1,)).tolist() == [[1, 1, 0, 0, 0, 0]]
    mask = np.zeros((1, 6), bool)
    mask[0, 0] = True
    assert dilate(mask, (1,), periodic=(1,)).tolist() == [[1, 1, 0, 0, 0, 1]]
    assert dilate(mask, (0,)).tolist() == mask.tolist()  # an axis of one value: no neighbour


def test_periodic_dims_only_for_a_full_turn():
    full = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    assert periodic_dims({"Delta0": full, "E0": np.arange(12.0)}) == ("Delta0",)
    assert periodic_dims({"Delta0": np.linspace(0, 2 * np.pi, 12)}) == ()  # endpoint twice
    assert periodic_dims({"Delta0": np.linspace(0, np.pi, 12, endpoint=False)}) == ()
