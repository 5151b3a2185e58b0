"""The radius grid answers as a KD-tree over each label's points does."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import semloc.geometry.nearest as nearest
from semloc.geometry.nearest import RadiusGrid


def _reference(points, labels, x, xl, radius):
    """Nearest same-label point within radius by one KD-tree per label."""
    d = np.full(len(x), np.inf)
    j = np.full(len(x), len(points))
    for lab in np.unique(xl):
        rows = np.flatnonzero(labels == lab) if labels is not None else np.arange(len(points))
        if rows.size == 0:
            continue
        m = xl == lab
        dd, jj = cKDTree(points[rows]).query(x[m], distance_upper_bound=radius)
        ok = np.isfinite(dd)
        d_m = np.full(m.sum(), np.inf)
        j_m = np.full(m.sum(), len(points))
        d_m[ok], j_m[ok] = dd[ok], rows[jj[ok]]
        d[m], j[m] = d_m, j_m
    return d, j


def test_hand_case():
    # two labels on a line; the query at x=0.3 (label 1) skips the closer label-2 point
    pts = np.array([[0.0, 0, 0], [0.25, 0, 0], [1.0, 0, 0]])
    lab = np.array([1, 2, 1])
    g = RadiusGrid(pts, lab, 0.5)
    d, j = g.query(np.array([[0.3, 0, 0], [0.3, 0, 0], [5.0, 0, 0]]), np.array([1, 2, 1]))
    assert j.tolist() == [0, 1, 3] and d[0] == pytest.approx(0.3) and d[1] == pytest.approx(0.05)
    assert np.isinf(d[2])
    # any label: the nearest point whatever its class
    d, j = RadiusGrid(pts, None, 0.5).query(np.array([[0.3, 0, 0]]))
    assert j.tolist() == [1] and d[0] == pytest.approx(0.05)
    # a label the grid holds no point of: no answer
    d, j = g.query(np.array([[0.0, 0, 0]]), np.array([7]))
    assert np.isinf(d[0]) and j[0] == 3


def test_empty_cloud_and_bad_radius():
    g = RadiusGrid(np.zeros((0, 3)), np.zeros(0, np.int64), 0.1)
    d, j = g.query(np.zeros((2, 3)), np.zeros(2, np.int64))
    assert np.isinf(d).all() and (j == 0).all()
    with pytest.raises(ValueError, match="radius"):
        RadiusGrid(np.zeros((1, 3)), None, 0.0)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 400),
    radius=st.sampled_from([0.05, 0.13, 0.4, 1.0]),
    n_labels=st.integers(1, 5),
    any_label=st.booleans(),
)
def test_matches_kdtree(seed, n, radius, n_labels, any_label):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-2, 2, (n, 3)) * rng.uniform(0.1, 1, 3)
    lab = rng.integers(0, n_labels, n)
    x = np.vstack([pts + rng.normal(0, radius, pts.shape), rng.uniform(-3, 3, (50, 3))])
    xl = rng.integers(0, n_labels + 1, len(x))  # one label with no point at all
    g = RadiusGrid(pts, None if any_label else lab, radius)
    d, j = g.query(x, xl)
    ref_d, ref_j = _reference(pts, None if any_label else lab, x,
                              np.zeros(len(x), int) if any_label else xl, radius)  # fmt: skip
    assert np.array_equal(np.isfinite(d), np.isfinite(ref_d))
    ok = np.isfinite(d)
    np.testing.assert_allclose(d[ok], ref_d[ok], rtol=0, atol=1e-12)
    assert np.array_equal(j[~ok], ref_j[~ok])
    # the same point, or one exactly as far
    far = np.linalg.norm(pts[j[ok]] - x[ok], axis=1)
    np.testing.assert_allclose(far, ref_d[ok], rtol=0, atol=1e-12)


def test_fallback_without_numba(monkeypatch):
    """Without the compiled kernel the grid answers from a KD-tree, the same way."""
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 3, (300, 3))
    lab = rng.integers(0, 3, 300)
    x = pts + rng.normal(0, 0.1, pts.shape)
    fast = RadiusGrid(pts, lab, 0.2).query(x, lab)
    monkeypatch.setattr(nearest, "_kernels", lambda: None)
    slow_grid = RadiusGrid(pts, lab, 0.2)
    assert slow_grid._tree is not None
    slow = slow_grid.query(x, lab)
    assert np.array_equal(np.isfinite(fast[0]), np.isfinite(slow[0]))
    ok = np.isfinite(fast[0])
    np.testing.assert_allclose(fast[0][ok], slow[0][ok], atol=1e-12)


@pytest.mark.parametrize("radius", [0.05, 0.1, 0.25])
def test_ties_and_cube_boundaries_match_brute_force(radius):
    """Points on a lattice that the cubes' faces pass through, queried from lattice
    points and midpoints: many partners exactly as far as each other, some across a
    face. The nearest (and, among equals, the lowest index) is found, whichever cube it
    lies in, so skipping cubes further than the best partner loses nothing."""
    rng = np.random.default_rng(7)
    lattice = np.stack(np.meshgrid(*[np.arange(0, 1.0001, 0.05)] * 3), -1).reshape(-1, 3)
    pts = lattice[rng.permutation(len(lattice))[:3000]]
    lab = rng.integers(0, 2, len(pts))
    x = np.vstack([lattice[:500], lattice[:500] + 0.025, lattice[:500] + np.array([0.025, 0, 0])])
    xl = rng.integers(0, 2, len(x))
    d, j = RadiusGrid(pts, lab, radius).query(x, xl)
    r2 = np.nextafter(radius**2, np.inf)
    dd = ((x[:, None, :] - pts[None, :, :]) ** 2).sum(-1)
    dd[(xl[:, None] != lab[None, :]) | (dd > r2)] = np.inf
    best = dd.min(axis=1)
    ref_j = np.where(np.isfinite(best), np.argmin(dd, axis=1), len(pts))  # lowest index of ties
    assert np.array_equal(j, ref_j)
    np.testing.assert_allclose(d[np.isfinite(best)], np.sqrt(best[np.isfinite(best)]), atol=1e-12)


_CACHE_CHECK = """
import numpy as np
from semloc.geometry import estimate_normals
from semloc.geometry.nearest import RadiusGrid
from semloc.matching.icp import _normal_equations
from semloc.geometry import _nearest_kernels as nk
from semloc.geometry.normals import _KERNELS as normals
from semloc.matching.icp import _KERNELS as steps
from semloc.matching import _register_kernels as rk
from semloc.matching import _verify_kernels as vk
from semloc.matching.verify import _inlier_counts
from semloc.matching.register import _cell_maps, _phases
p = np.random.default_rng(0).normal(size=(200, 3))
lab = np.zeros(200, np.int64)
RadiusGrid(p, lab, 0.3).query(p[:5], lab[:5])
estimate_normals(p, 12, at=p[:5])
_normal_equations(p, p + 0.01, p / np.linalg.norm(p, axis=1)[:, None], 0.02, 4, np.eye(3)[2])
_cell_maps(np.zeros((3, 2), np.int64), np.array([1, 5, 7]), (2, 2), _phases(0))
kernels = [rk.raster_cells, nk.build_table, nk.query, nk.cube_keys, nk.sort_buckets]
_inlier_counts(np.eye(3)[None], np.zeros((1, 3)), p, p, np.arange(3), np.arange(3), np.ones(3))
kernels += [normals.get(), steps.get(), vk.inlier_counts]
print(sum(sum(k.stats.cache_misses.values()) for k in kernels))
"""


def test_compiled_kernels_load_from_the_disk_cache_in_a_new_process():
    """A second process compiles none of the alignment's kernels again (a kernel that calls other
    compiled functions from a closure got a new cache key in every process: ~4 s)."""
    import subprocess
    import sys

    pytest.importorskip("numba")
    runs = [
        subprocess.run([sys.executable, "-c", _CACHE_CHECK], capture_output=True, text=True)
        for _ in range(2)
    ]
    assert all(r.returncode == 0 for r in runs), runs[-1].stderr
    assert runs[1].stdout.strip() == "0"
