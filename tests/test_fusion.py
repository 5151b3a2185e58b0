"""Bayesian multi-view fusion: projection, visibility, the log-space update, conversions."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.fusion import (
    Fuser,
    FusionConfig,
    estimate_spacing,
    fuse_frames,
    labels_from_probs,
    project,
    scores_to_probs,
    splat_size,
)

# 4 x 4 image, fx = fy = 2, principal point at the centre
K4 = (2.0, 2.0, 1.5, 1.5)


def _pose(t=(0.0, 0.0, 0.0), R=None) -> np.ndarray:
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = t
    return T


def _maps(values: dict[tuple[int, int], list[float]], c: int = 3, shape=(4, 4)) -> np.ndarray:
    """A (h, w, c) map, uniform except at the given (row, col) pixels."""
    m = np.full((*shape, c), 1.0 / c)
    for (r, col), v in values.items():
        m[r, col] = v
    return m


# p0 -> pixel (row 2, col 2); p1 -> pixel (1, 1); p2 behind the camera;
# p3 on p0's pixel but twice as far: occluded by p0
POINTS = np.array([[0.0, 0.0, 2.0], [-1.0, -1.0, 2.0], [0.0, 0.0, -2.0], [0.0, 0.0, 4.0]])


def test_project_eq7_pixels_depths_and_frustum():
    u, v, z, in_view = project(POINTS, _pose(), K4, 4, 4)
    np.testing.assert_allclose(u[[0, 1, 3]], [1.5, 0.5, 1.5])
    np.testing.assert_allclose(v[[0, 1, 3]], [1.5, 0.5, 1.5])
    np.testing.assert_allclose(z, [2, 2, -2, 4])
    assert np.isnan(u[2]) and np.isnan(v[2])
    assert in_view.tolist() == [True, True, False, True]
    # the camera moved 1 m back (camera-to-world translation -1 along z): depths grow by 1
    u2, _, z2, _ = project(POINTS, _pose((0, 0, -1)), K4, 4, 4)
    np.testing.assert_allclose(z2, [3, 3, -1, 5])
    np.testing.assert_allclose(u2[1], 2 * -1 / 3 + 1.5)
    # a camera turned 180 degrees about y sees the point behind the original camera
    Ry = np.diag([-1.0, 1.0, -1.0])
    _, _, z3, in3 = project(POINTS, _pose(R=Ry), K4, 4, 4)
    assert in3.tolist() == [False, False, True, False]
    np.testing.assert_allclose(z3[2], 2)


def test_hand_computed_posterior_behind_and_occluded_untouched():
    f1 = _maps({(2, 2): [0.5, 0.3, 0.2], (1, 1): [0.1, 0.1, 0.8]})
    f2 = _maps({(2, 2): [0.2, 0.6, 0.2], (1, 1): [0.5, 0.25, 0.25]})
    frames = [(_pose(), f1, None), (_pose((0, 0, -1)), f2, None)]
    probs, counts = fuse_frames(POINTS, frames, K4, 4, 4, FusionConfig(splat=1))
    assert probs.shape == (4, 3) and probs.dtype == np.float32
    assert counts.tolist() == [2, 2, 0, 0]
    e0 = np.array([0.5 * 0.2, 0.3 * 0.6, 0.2 * 0.2])
    e1 = np.array([0.1 * 0.5, 0.1 * 0.25, 0.8 * 0.25])
    np.testing.assert_allclose(probs[0], e0 / e0.sum(), rtol=1e-5)
    np.testing.assert_allclose(probs[1], e1 / e1.sum(), rtol=1e-5)
    # behind the camera and occluded: exactly the uniform start
    np.testing.assert_array_equal(probs[2], np.full(3, 1 / 3, np.float32))
    np.testing.assert_array_equal(probs[3], np.full(3, 1 / 3, np.float32))
    labels, conf = labels_from_probs(probs, counts)
    assert labels.tolist() == [2, 3, 0, 0]
    np.testing.assert_allclose(conf[:2], [e0.max() / e0.sum(), e1.max() / e1.sum()], rtol=1e-5)
    assert conf[2] == conf[3] == 0


def test_float16_maps_give_the_same_posterior():
    f1 = _maps({(2, 2): [0.5, 0.3, 0.2]}).astype(np.float16)
    f2 = _maps({(2, 2): [0.2, 0.6, 0.2]}).astype(np.float16)
    frames = [(_pose(), f1, None), (_pose(), f2, None)]
    probs, _ = fuse_frames(POINTS[:1], frames, K4, 4, 4, FusionConfig(splat=1))
    e = f1[2, 2].astype(np.float64) * f2[2, 2].astype(np.float64)
    np.testing.assert_allclose(probs[0], e / e.sum(), rtol=1e-5)


def test_many_frames_do_not_underflow():
    # 2000 frames at p = 0.01 / 0.99: a probability-space product underflows to 0 / 0
    f = _maps({(2, 2): [0.01, 0.99, 1e-9]})
    probs, counts = fuse_frames(POINTS[:1], [(_pose(), f, None)] * 2000, K4, 4, 4)
    assert counts[0] == 2000
    assert np.isfinite(probs).all()
    np.testing.assert_allclose(probs[0], [0, 1, 0], atol=1e-6)


def test_resolution_mismatch_samples_the_scaled_pixel():
    # 8 x 6 image, one point at every pixel centre on the plane z = 1;
    # the probability map is at half resolution (3 x 4), one-hot, class = map pixel index
    W, H, fx = 8, 6, 8.0
    K = (fx, fx, (W - 1) / 2, (H - 1) / 2)
    rows, cols = np.mgrid[0:H, 0:W]
    z = 1.0
    pts = np.column_stack(
        [(cols.ravel() - K[2]) * z / fx, (rows.ravel() - K[3]) * z / fx, np.full(W * H, z)]
    )
    c = 12
    probs = np.zeros((3, 4, c), np.float32)
    for r in range(3):
        for q in range(4):
            probs[r, q, r * 4 + q] = 1.0
    out, counts = fuse_frames(pts, [(_pose(), probs, None)], K, W, H, FusionConfig(splat=1))
    assert (counts == 1).all()
    expected = (rows.ravel() // 2) * 4 + cols.ravel() // 2
    assert out.argmax(axis=1).tolist() == expected.tolist()
    # a map at a non-integer ratio (6 x 5 for 8 x 6): nearest, centre of the image pixel
    probs2 = np.zeros((5, 6, 30), np.float32)
    for r in range(5):
        for q in range(6):
            probs2[r, q, r * 6 + q] = 1.0
    out2, _ = fuse_frames(pts, [(_pose(), probs2, None)], K, W, H, FusionConfig(splat=1))
    er = np.floor((rows.ravel() + 0.5) * 5 / H).astype(int)
    ec = np.floor((cols.ravel() + 0.5) * 6 / W).astype(int)
    assert out2.argmax(axis=1).tolist() == (er * 6 + ec).tolist()


def test_zero_lock_is_lifted():
    # the paper's conversion gives class 0 exactly zero in the first frame ...
    first = scores_to_probs(np.array([0.0, 2.0, 1.0]), "paper")
    assert first[0] == 0.0
    later = np.array([0.9, 0.05, 0.05])
    frames = [(_pose(), _maps({(2, 2): first}), None)]
    frames += [(_pose(), _maps({(2, 2): later}), None)] * 4
    probs, _ = fuse_frames(POINTS[:1], frames, K4, 4, 4, FusionConfig(floor=1e-4))
    # ... which a probability-space product keeps at 0 for ever; here later frames win
    assert np.prod([first[0]] + [later[0]] * 4) == 0.0
    assert probs[0].argmax() == 0
    lp = np.log(np.maximum(first, 1e-4)) + 4 * np.log(later)
    e = np.exp(lp - lp.max())
    np.testing.assert_allclose(probs[0], e / e.sum(), rtol=1e-4)


def test_scores_to_probs_hand_values():
    np.testing.assert_allclose(scores_to_probs([1.0, 3.0, 2.0], "paper"), [0, 2 / 3, 1 / 3])
    np.testing.assert_allclose(scores_to_probs([5.0, 5.0], "paper"), [0.5, 0.5])
    np.testing.assert_allclose(scores_to_probs([0.0, np.log(2)], "softmax"), [1 / 3, 2 / 3])
    np.testing.assert_allclose(
        scores_to_probs([0.0, 2 * np.log(2)], "softmax", temperature=2.0),
        [1 / 3, 2 / 3],
        rtol=1e-6,
    )
    np.testing.assert_allclose(scores_to_probs([1000.0, 1000.0], "softmax"), [0.5, 0.5])
    np.testing.assert_allclose(scores_to_probs([2.0, 6.0], "probs"), [0.25, 0.75])
    np.testing.assert_allclose(scores_to_probs([0.0, 0.0], "probs"), [0.5, 0.5])
    maps = scores_to_probs(np.arange(24.0).reshape(2, 3, 4), "paper")
    assert maps.shape == (2, 3, 4) and maps.dtype == np.float32
    np.testing.assert_allclose(maps[1, 2], [0, 1 / 6, 2 / 6, 3 / 6])
    with pytest.raises(ValueError):
        scores_to_probs([1.0], "bogus")
    with pytest.raises(ValueError):
        scores_to_probs([1.0, 2.0], "softmax", temperature=0)
    with pytest.raises(ValueError):
        scores_to_probs([-1.0, 2.0], "probs")


def test_non_finite_or_missing_pose_is_skipped_with_a_warning(caplog):
    f = _maps({(2, 2): [0.5, 0.3, 0.2]})
    bad = _pose()
    bad[0, 3] = np.nan
    fuser = Fuser(POINTS, K4, 4, 4, 3, FusionConfig(splat=1))
    with caplog.at_level(logging.WARNING, logger="semloc.fusion"):
        assert fuser.add_frame(bad, f) is False
        assert fuser.add_frame(None, f) is False
        assert fuser.add_frame(_pose(), f) is True
    assert sum("skipped" in r.getMessage() for r in caplog.records) == 2
    assert (fuser.frames_used, fuser.frames_skipped) == (1, 2)
    probs, counts = fuser.result()
    assert counts.tolist() == [1, 1, 0, 0]  # p1 saw a uniform pixel
    np.testing.assert_allclose(probs[0], [0.5, 0.3, 0.2], rtol=1e-6)
    np.testing.assert_allclose(probs[1], [1 / 3] * 3, rtol=1e-6)


def test_depth_image_decides_visibility():
    # p0 at z = 2 and p3 at z = 4 share a pixel; the depth image says the surface is at 4
    depth = np.zeros((4, 4))
    depth[2, 2] = 4.0
    f = _maps({(2, 2): [0.1, 0.1, 0.8]})
    _, counts = fuse_frames(POINTS, [(_pose(), f, depth)], K4, 4, 4)
    assert counts.tolist() == [0, 0, 0, 1]  # p1's pixel has no depth reading (0)
    # a depth image at half resolution is sampled at the scaled pixel
    half = np.zeros((2, 2))
    half[1, 1] = 2.0
    _, counts = fuse_frames(POINTS, [(_pose(), f, half)], K4, 4, 4)
    assert counts.tolist() == [1, 0, 0, 0]


def _two_planes():
    """A sparse near plane (a point every 3rd pixel, z = 1) in front of a dense far one."""
    W = H = 30
    fx, c = 30.0, 14.5
    near = [((q - c) / fx, (r - c) / fx, 1.0) for r in range(0, 30, 3) for q in range(0, 30, 3)]
    far = [((q - c) * 2 / fx, (r - c) * 2 / fx, 2.0) for r in range(30) for q in range(30)]
    pts = np.array(near + far)
    return pts, len(near), (fx, fx, c, c), W, H


def test_splat_keeps_a_sparse_cloud_from_seeing_through_itself():
    pts, n_near, K, W, H = _two_planes()
    f = np.full((H, W, 2), 0.5)
    # a 1-pixel z-buffer sees the far plane between the near points
    _, leak = fuse_frames(pts, [(_pose(), f, None)], K, W, H, FusionConfig(splat=1))
    assert (leak[:n_near] == 1).all() and leak[n_near:].sum() == 900 - n_near
    # 3 x 3 splats (the footprint of the near plane's 0.1 m spacing) close the gaps;
    # the far points near the image border, outside every splat, stay visible
    for cfg in (FusionConfig(splat=3), FusionConfig(spacing=0.1)):
        _, counts = fuse_frames(pts, [(_pose(), f, None)], K, W, H, cfg)
        assert (counts[:n_near] == 1).all()
        far = counts[n_near:].reshape(30, 30)
        assert far[:29, :29].sum() == 0
        assert far[29].all() and far[:, 29].all()


def test_splat_size_and_spacing_hand_values():
    assert splat_size(np.array([2.0, 2.0]), 30.0, 0.1, 7) == 3  # footprint 1.5 px
    assert splat_size(np.array([1.0]), 30.0, 0.1, 7) == 3  # exactly 3 px
    assert splat_size(np.array([1.0]), 30.0, 0.01, 7) == 1
    assert splat_size(np.array([1.0]), 30.0, 1.0, 8) == 7  # capped at the largest odd size
    assert splat_size(np.array([]), 30.0, 0.1, 7) == 1
    g = np.mgrid[0:50, 0:50].reshape(2, -1).T * 0.02
    grid = np.column_stack([g, np.zeros(len(g))])
    assert estimate_spacing(grid) == pytest.approx(0.02)
    assert estimate_spacing(grid, sample=500) == pytest.approx(0.02, rel=0.3)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(1, 150),
    n_classes=st.integers(2, 37),
)
def test_rendered_labels_fuse_back(seed, n, n_classes):
    """Render a labelled cloud from a pose (one-hot at the nearest point of each pixel) and
    fuse that frame back: every visible point gets its own label, hidden points none."""
    rng = np.random.default_rng(seed)
    W, H = 16, 12
    fx = 14.0
    K = (fx, fx, (W - 1) / 2, (H - 1) / 2)
    # camera-frame points at pixel centres, some behind the camera
    col = rng.integers(0, W, n)
    row = rng.integers(0, H, n)
    z = rng.uniform(0.5, 6.0, n) * rng.choice([1.0, 1.0, 1.0, -1.0], n)
    pc = np.column_stack([(col - K[2]) * z / fx, (row - K[3]) * z / fx, z])
    labels = rng.integers(0, n_classes, n)
    # a random camera-to-world pose
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    x, y, zq, w = q
    R = np.array(
        [
            [1 - 2 * (y * y + zq * zq), 2 * (x * y - zq * w), 2 * (x * zq + y * w)],
            [2 * (x * y + zq * w), 1 - 2 * (x * x + zq * zq), 2 * (y * zq - x * w)],
            [2 * (x * zq - y * w), 2 * (y * zq + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    t = rng.uniform(-3, 3, 3)
    T = _pose(t, R)
    world = pc @ R.T + t
    # render: per pixel, the label of the nearest point in front (independent loop)
    nearest: dict[tuple[int, int], int] = {}
    for i in range(n):
        if z[i] > 0.1:
            key = (row[i], col[i])
            if key not in nearest or z[i] < z[nearest[key]]:
                nearest[key] = i
    frame = np.full((H, W, n_classes), 1.0 / n_classes, np.float32)
    for (r, c), i in nearest.items():
        frame[r, c] = 0.0
        frame[r, c, labels[i]] = 1.0
    probs, counts = fuse_frames(world, [(T, frame, None)], K, W, H, FusionConfig(splat=1))
    visible = sorted(nearest.values())
    assert (probs[visible].argmax(axis=1) == labels[visible]).all()
    assert (counts[visible] == 1).all()
    for i in range(n):
        if i in nearest.values():
            continue
        if z[i] <= 0.1 or z[i] > 1.03 * z[nearest[(row[i], col[i])]]:
            assert counts[i] == 0
            np.testing.assert_allclose(probs[i], 1.0 / n_classes, rtol=1e-6)


def test_block_culling_changes_nothing_but_the_work():
    """Frustum culling of whole cubes gives the same posterior as projecting every point."""
    from semloc.bench.fusion import K, bench_poses, bench_probs, bench_scene
    from semloc.fusion import Fuser, FusionConfig

    pts = bench_scene(30_000, seed=2)
    poses, maps = bench_poses(4, seed=2), bench_probs(2, seed=2)
    out = []
    for block in (0.0, 0.5):
        f = Fuser(pts, K, 640, 480, maps[0].shape[2], FusionConfig(block=block, spacing=0.05))
        for i, T in enumerate(poses):
            f.add_frame(T, maps[i % 2])
        out.append(f.result())
    assert out[0][1].sum() > 0  # some points were seen
    np.testing.assert_array_equal(out[0][1], out[1][1])
    np.testing.assert_array_equal(out[0][0], out[1][0])
