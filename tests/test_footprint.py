"""The co-visible shared space (semloc.geometry.footprint), by hand and its properties."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import ShapeError
from semloc.geometry import rigid
from semloc.geometry.footprint import covisible_shared
from semloc.geometry.voxels import shared_fraction, voxel_set


def _strip(xs, z=0.5):
    return np.array([[x + 0.5, 0.5, z] for x in xs], float)


def test_covisible_shared_by_hand():
    """1 m voxels, no closing, no floor. Target: x voxels 0..3 at z 0. Source: 2..5.
    Both saw x = 2, 3: common {2, 3} of A' = {2, 3}, B' = {2, 3}: 1, where the plain
    share is 2 / 4. A source voxel above the common floor plan that the target does not
    occupy (x = 1, z voxel 1) is a disagreement: A' = {1 (z 1), 2, 3}, and B' =
    {1, 2, 3} (the source now covers cell 1): 2 / 3."""
    target, source = _strip(range(4)), _strip(range(2, 6))
    one = {"close": 0, "min_seen": 0.0}
    assert covisible_shared(source, target, np.eye(4), 1.0, **one) == pytest.approx(1.0)
    plain = shared_fraction(voxel_set(source, np.eye(4), 1.0), voxel_set(target, np.eye(4), 1.0))
    assert plain == pytest.approx(2 / 4)
    extra = np.vstack([source, [[1.5, 0.5, 1.5]]])
    assert covisible_shared(extra, target, np.eye(4), 1.0, **one) == pytest.approx(2 / 3)
    # the floor: the co-visible voxels count as at least min_seen of the smaller cloud
    floored = covisible_shared(source, target, np.eye(4), 1.0, close=0, min_seen=1.0)
    assert floored == pytest.approx(plain)
    # nothing in common: 0; the pose is applied to the source
    far = rigid(np.eye(3), np.array([50.0, 0, 0]))
    assert covisible_shared(source, target, far, 1.0, **one) == 0.0
    back = rigid(np.eye(3), np.array([-2.0, 0, 0]))  # source onto x 0..3: the same strip
    assert covisible_shared(source, target, back, 1.0, **one) == pytest.approx(1.0)


def test_closing_puts_a_hole_in_the_floor_plan_back():
    """1 m voxels. The target: cells x 0..4 but 2, y 0..2, at two heights (24 voxels);
    its floor plan has a hole at x = 2. The source: the same cells at the lower height
    (12 voxels, all common) and one voxel above the hole, at (2, 1). Unclosed, that
    voxel is off the target's plan: A' = 12, B' = 24, 12 / 12. One closing step fills
    the hole's middle cell (2, 1) (4-connected: (2, 0) and (2, 2) stay open, their
    outer neighbours being empty): A' = 13, and the voxel the target lacks counts,
    12 / 13."""
    cells = [[x + 0.5, y + 0.5] for x in (0, 1, 3, 4) for y in range(3)]
    low = np.array([[x, y, 0.5] for x, y in cells])
    target = np.vstack([low, low + np.array([0, 0, 1.0])])
    source = np.vstack([low, [[2.5, 1.5, 1.5]]])
    kw = {"min_seen": 0.0}
    assert covisible_shared(source, target, np.eye(4), 1.0, close=0, **kw) == pytest.approx(1.0)
    closed = covisible_shared(source, target, np.eye(4), 1.0, close=1, **kw)
    assert closed == pytest.approx(12 / 13)


@pytest.mark.parametrize("seed", range(5))
def test_full_views_equal_the_plain_share_and_it_is_symmetric(seed):
    """Two clouds over one floor plan (every cell covered by both): the co-visible share
    equals the plain one. Swapping the sides (the pose inverted) keeps it, and shifting
    both by whole voxels changes nothing."""
    rng = np.random.default_rng(seed)
    grid = np.array([[x, y] for x in range(6) for y in range(5)], float) + 0.5
    floor = np.column_stack([grid, np.full(len(grid), 0.1)])
    a = np.vstack([floor, rng.uniform([0, 0, 1], [6, 5, 4], (40, 3))])
    b = np.vstack([floor, rng.uniform([0, 0, 1], [6, 5, 4], (60, 3))])
    plain = shared_fraction(voxel_set(a, np.eye(4), 1.0), voxel_set(b, np.eye(4), 1.0))
    seen = covisible_shared(a, b, np.eye(4), 1.0, close=0, min_seen=0.0)
    assert seen == pytest.approx(plain)
    T = rigid(np.eye(3), np.array([1.0, -2.0, 3.0]))
    assert covisible_shared(b, a, np.eye(4), 1.0, close=0, min_seen=0.0) == pytest.approx(seen)
    moved = covisible_shared(a, b @ T[:3, :3].T + T[:3, 3], T, 1.0, close=0, min_seen=0.0)
    assert moved == pytest.approx(seen)


def test_no_points_and_bad_shapes():
    empty = np.zeros((0, 3))
    assert covisible_shared(empty, _strip(range(3)), np.eye(4), 1.0) == 0.0
    nan = np.full((2, 3), np.nan)
    assert covisible_shared(_strip(range(3)), nan, np.eye(4), 1.0) == 0.0
    with pytest.raises(ShapeError, match="source"):
        covisible_shared(np.zeros((3, 2)), _strip(range(3)), np.eye(4), 1.0)
    with pytest.raises(ShapeError, match="pose"):
        covisible_shared(_strip(range(3)), _strip(range(3)), np.eye(3), 1.0)


@pytest.mark.parametrize("seed", [29, 33])
def test_two_partial_views_agree_where_both_saw(seed):
    """Two simulated views of one room that share a 16% strip: at the true pose they
    share under a third of the smaller's space, but agree on nearly all the space both
    saw; turned 10 degrees off the truth, they no longer do."""
    from semloc.bench.register import partial_views
    from semloc.geometry import so3_exp

    src, _, tgt, _, truth = partial_views(seed)
    plain = shared_fraction(voxel_set(src, truth, 0.2), voxel_set(tgt, np.eye(4), 0.2))
    assert plain < 0.35
    assert covisible_shared(src, tgt, truth, 0.2) > 0.9
    turned = rigid(so3_exp(np.array([0.0, 0.0, np.radians(10.0)])), np.zeros(3)) @ truth
    assert covisible_shared(src, tgt, turned, 0.2) < 0.7
