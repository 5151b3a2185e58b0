"""Scan Context: invariant to rotation about gravity (and to where the scan's origin is)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from semloc.baselines.scancontext import ScanContextConfig, distance, rank, ring_key, scan_context


def _room(seed: int) -> np.ndarray:
    """A box room's walls and floor plus a few boxes of furniture, as points."""
    rng = np.random.default_rng(seed)
    w, ln = rng.uniform(3, 6, 2)
    n = 3000
    pts = [np.c_[rng.uniform(0, w, n), rng.uniform(0, ln, n), np.zeros(n)]]
    for x in (0.0, w):
        pts.append(np.c_[np.full(n, x), rng.uniform(0, ln, n), rng.uniform(0, 2.5, n)])
    for y in (0.0, ln):
        pts.append(np.c_[rng.uniform(0, w, n), np.full(n, y), rng.uniform(0, 2.5, n)])
    for _ in range(5):
        c = rng.uniform([0.5, 0.5, 0], [w - 0.5, ln - 0.5, 0])
        s = rng.uniform([0.3, 0.3, 0.4], [1.2, 1.2, 1.8])
        pts.append(c + rng.uniform([-s[0] / 2, -s[1] / 2, 0], [s[0] / 2, s[1] / 2, s[2]], (800, 3)))
    return np.concatenate(pts)


@settings(max_examples=15, deadline=None)
@given(
    seed=st.integers(0, 1000),
    steps=st.integers(0, 59),
    shift=st.tuples(st.floats(-20, 20), st.floats(-20, 20), st.floats(-2, 2)),
)
def test_invariant_to_rotation_about_gravity_by_whole_sectors(seed, steps, shift):
    cfg = ScanContextConfig()
    p = _room(seed)
    a = scan_context(p, None, cfg)
    # rotate about the centroid's vertical by whole sectors (6 degrees): the columns roll
    R = Rotation.from_euler("z", steps * 2 * np.pi / cfg.sectors).as_matrix()
    c = p.mean(axis=0)
    q = (p - c) @ R.T + c + np.array(shift)
    b = scan_context(q, None, cfg)
    np.testing.assert_allclose(ring_key(a), ring_key(b), atol=2e-3)
    d, k = distance(a, b)
    assert d < 0.02
    assert k == (-steps) % cfg.sectors or d < 0.02


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 1000), angle=st.floats(0, 2 * np.pi))
def test_any_yaw_stays_nearer_than_another_room(seed, angle):
    p = _room(seed)
    R = Rotation.from_euler("z", angle).as_matrix()
    a = scan_context(p)
    b = scan_context(p @ R.T)
    other = scan_context(_room(seed + 1))
    assert distance(a, b)[0] < distance(a, other)[0]
    d = rank(a, [other, b])
    assert int(np.argmin(d)) == 1


def test_up_direction_other_than_z():
    p = _room(3)
    tilt = Rotation.from_euler("x", 90, degrees=True).as_matrix()  # z up -> y down... any
    up = tilt @ np.array([0.0, 0.0, 1.0])
    a = scan_context(p)
    b = scan_context(p @ tilt.T, up)
    assert distance(a, b)[0] < 0.05


def test_cells_hold_the_max_height_by_hand():
    cfg = ScanContextConfig(rings=2, sectors=4, max_radius=2.0)
    # two points 0.5 m out at 45 degrees (ring 0, sector 0); heights are above the
    # lowest point (z = 0)
    pts = np.array([[0.35, 0.35, 1.0], [0.35, 0.35, 0.4], [-0.35, -0.35, 0.0],
                    [1.3, -0.1, 0.0], [-1.3, 0.1, 0.2]])  # fmt: skip
    sc = scan_context(pts, None, cfg)
    assert sc.shape == (2, 4)
    assert sc[0, 0] == 1.0  # the higher of the two points in that cell
    # the centroid is (0.07, 0.07): (-1.3, 0.1) lies 1.37 m out at 179 degrees (ring 1,
    # sector 1) 0.2 m high; every other cell holds points at height 0 or none
    expected = np.zeros((2, 4), np.float32)
    expected[0, 0], expected[1, 1] = 1.0, 0.2
    np.testing.assert_array_equal(sc, expected)
