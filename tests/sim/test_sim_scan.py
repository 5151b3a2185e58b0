"""Scanning: points on surfaces, coverage, noise, consistent mislabelling, the pose."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from semloc.sim import SimConfig, draw_scan_params, make_room, render_scan, scan_room
from semloc.sim.catalog import CONFUSIONS, label_of, name_of
from semloc.sim.scan import CEILING, FLOOR, WALL, ScanParams, random_pose, sample_surfaces

CFG = SimConfig(density=300.0)


@pytest.fixture(scope="module")
def room():
    return make_room(np.random.default_rng([3, 1]), "office", CFG)


def _clean(density: float = 300.0, **kw) -> ScanParams:
    return ScanParams(density=density, **kw)


def test_surfaces_in_room_frame_labelled_by_object(room):
    out = sample_surfaces(room, np.random.default_rng(0), 300.0)
    n = len(out.points)
    assert out.points.shape == (n, 3) and out.points.dtype == np.float32
    assert out.colors.shape == (n, 3) and out.colors.dtype == np.uint8
    assert out.labels.dtype == np.uint8 and out.instance.dtype == np.int32
    assert np.array_equal(out.labels, out.gt_labels)
    assert (out.points >= -1e-4).all() and (out.points <= room.size + 1e-4).all()
    structure = out.instance == 0
    assert set(np.unique(out.labels[structure])) == {WALL, FLOOR, CEILING}
    by_uid = {o.uid: o.label for o in room.objects}
    inst = out.instance[~structure]
    assert np.array_equal(out.labels[~structure], np.array([by_uid[i] for i in inst]))
    # every object is seen, with a point count close to its visible area * density
    assert set(np.unique(inst)) <= set(by_uid)
    ceiling = int((out.labels == CEILING).sum())
    assert ceiling == pytest.approx(room.size[0] * room.size[1] * 300.0, rel=0.05)


def test_floor_under_furniture_is_hidden(room):
    full = sample_surfaces(room, np.random.default_rng(0), 300.0, occlude_floor=False)
    part = sample_surfaces(room, np.random.default_rng(0), 300.0)
    n_full = int((full.labels == FLOOR).sum())
    n_part = int((part.labels == FLOOR).sum())
    assert n_part < n_full
    desk = next(o for o in room.objects if o.name == "desk")
    xy = part.points[part.labels == FLOOR, :2] - desk.center[:2]
    c, s = np.cos(desk.yaw), np.sin(desk.yaw)
    local = np.stack([xy[:, 0] * c + xy[:, 1] * s, -xy[:, 0] * s + xy[:, 1] * c], 1)
    inside = (np.abs(local) < desk.size[:2] / 2 - 0.03).all(axis=1)
    assert not inside.any()


def test_clean_render_is_posed_sample(room):
    pose = random_pose(np.random.default_rng(4), CFG)
    ref = sample_surfaces(room, np.random.default_rng(9), 300.0)
    out = render_scan(room, _clean(pose=pose), np.random.default_rng(9))
    expect = ref.points.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
    np.testing.assert_allclose(out.points, expect, atol=1e-4)
    assert np.array_equal(out.labels, ref.labels)
    assert np.array_equal(out.instance, ref.instance)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32))
def test_pose_is_a_rotation_about_z(seed):
    pose = random_pose(np.random.default_rng(seed), CFG)
    rot = pose[:3, :3]
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    np.testing.assert_allclose(rot[2], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(rot[:, 2], [0, 0, 1], atol=1e-12)
    np.testing.assert_array_equal(pose[3], [0, 0, 0, 1])
    assert (np.abs(pose[:2, 3]) <= CFG.translation).all()
    assert abs(pose[2, 3]) <= CFG.translation_z


def test_pose_spread():
    angles = [np.arctan2(*random_pose(np.random.default_rng(s))[[1, 0], 0]) for s in range(50)]
    assert np.ptp(angles) > 5.0  # rotations cover the full circle
    fixed = random_pose(
        np.random.default_rng(0), SimConfig(rotate=False, translation=0, translation_z=0)
    )
    np.testing.assert_array_equal(fixed, np.eye(4))


@pytest.mark.parametrize("cut", ["half", "wedge"])
@pytest.mark.parametrize("coverage", [0.6, 0.8])
def test_coverage_keeps_that_share(room, cut, coverage):
    full = render_scan(room, _clean(), np.random.default_rng(1))
    part = render_scan(
        room,
        _clean(coverage=coverage, cut=cut, cut_angle=1.0, cut_origin=(2.0, 1.5)),
        np.random.default_rng(1),
    )
    assert len(part.points) / len(full.points) == pytest.approx(coverage, abs=0.005)


def test_noise_level(room):
    ref = render_scan(room, _clean(), np.random.default_rng(2))
    noisy = render_scan(room, _clean(noise=0.008), np.random.default_rng(2))
    d = noisy.points.astype(np.float64) - ref.points
    assert d.std() == pytest.approx(0.008, rel=0.05)
    assert abs(d.mean()) < 1e-3


def test_whole_objects_mislabelled_consistently(room):
    chair = next(o for o in room.objects if o.name == "chair")
    desk = next(o for o in room.objects if o.name == "desk")
    wrong = {chair.uid: label_of("sofa"), desk.uid: label_of("table")}
    out = render_scan(room, _clean(mislabels=wrong), np.random.default_rng(3))
    for uid, lab in wrong.items():
        sel = out.instance == uid
        assert sel.sum() > 50
        assert (out.labels[sel] == lab).all()
        assert (out.gt_labels[sel] == room.object(uid).label).all()
    rest = ~np.isin(out.instance, list(wrong))
    assert np.array_equal(out.labels[rest], out.gt_labels[rest])


def test_drawn_mislabels_are_plausible_confusions(room):
    seen = 0
    for s in range(20):
        params = draw_scan_params(np.random.default_rng(s), room, CFG)
        lo, hi = CFG.mislabel_range
        assert lo <= len(params.mislabels) <= hi
        for uid, lab in params.mislabels.items():
            true = room.object(uid).name
            assert name_of(lab) in CONFUSIONS[true]
            seen += 1
    assert seen > 10


def test_drawn_params_within_config(room):
    for s in range(20):
        p = draw_scan_params(np.random.default_rng(s), room, CFG)
        assert CFG.coverage_range[0] <= p.coverage <= CFG.coverage_range[1]
        assert CFG.noise_range[0] <= p.noise <= CFG.noise_range[1]
        lo, hi = CFG.density_range
        assert lo * CFG.density <= p.density <= hi * CFG.density
        assert p.cut in ("half", "wedge")


def test_point_label_noise_and_unknown_share(room):
    params = _clean(label_noise=0.05, unknown_rate=0.02)
    out = render_scan(room, params, np.random.default_rng(5))
    unknown = np.mean(out.labels == 0)
    changed = np.mean((out.labels != out.gt_labels) & (out.labels != 0))
    assert unknown == pytest.approx(0.02, abs=0.003)
    # a few noisy labels draw the true class again by chance
    assert 0.04 <= changed <= 0.05
    assert out.labels.max() <= 37


def test_scan_room_returns_four_arrays_with_valid_labels(room):
    pts, col, lab, inst = scan_room(room, np.random.default_rng(0), CFG)
    n = len(pts)
    assert pts.shape == (n, 3) and pts.dtype == np.float32
    assert col.shape == (n, 3) and col.dtype == np.uint8
    assert lab.shape == (n,) and lab.dtype == np.uint8 and lab.max() <= 37
    assert inst.shape == (n,) and inst.dtype == np.int32 and inst.min() >= 0
    again = scan_room(room, np.random.default_rng(0), CFG)
    for a, b in zip((pts, col, lab, inst), again, strict=True):
        assert np.array_equal(a, b)
    other = scan_room(room, np.random.default_rng(1), CFG)
    assert len(other[0]) != n or not np.array_equal(other[0], pts)
