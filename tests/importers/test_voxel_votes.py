"""VoxelGrid: packed keys give the same cloud; labels are voted per voxel."""

from __future__ import annotations

import numpy as np

from semloc.geometry.voxels import VoxelGrid


def test_centroids_and_majority_labels():
    pts = np.array([[0.001, 0.001, 0.001], [0.009, 0.001, 0.001], [0.004, 0.002, 0.003],
                    [0.051, 0.0, 0.0], [-0.005, 0.0, 0.0]])  # fmt: skip
    grid = VoxelGrid(0.01)
    grid.add(pts[:2], None, np.array([3, 5]))
    grid.add(pts[2:], None, np.array([5, 9, 2]))
    out, _ = grid.result()
    labels = grid.labels()
    # voxels sorted by index: (-1,0,0), (0,0,0), (5,0,0)
    assert np.allclose(out, [[-0.005, 0, 0], pts[:3].mean(axis=0), [0.051, 0, 0]])
    assert labels.tolist() == [2, 5, 9]


def test_ties_go_to_the_smaller_label_and_batches_merge():
    grid = VoxelGrid(1.0, merge_every=1)
    for lab in (7, 4, 7, 4):
        grid.add(np.array([[0.5, 0.5, 0.5]]), None, np.array([lab]))
    assert grid.labels().tolist() == [4]
    assert len(grid.result()[0]) == 1


def test_packed_keys_match_row_unique():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-3, 3, (5000, 3))
    cols = rng.integers(0, 256, (5000, 3)).astype(np.uint8)
    grid = VoxelGrid(0.1)
    grid.add(pts, cols)
    got, got_c = grid.result()
    keys = np.floor(pts / 0.1).astype(np.int64)
    uk, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    want = np.stack([np.bincount(inv, pts[:, d]) for d in range(3)], 1) / np.bincount(inv)[:, None]
    assert np.allclose(got, want)
    assert len(got_c) == len(uk)
