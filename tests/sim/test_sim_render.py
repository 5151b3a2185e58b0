"""The renderer: a hand-placed box lands on the pixels and depths the intrinsics give,
culling changes nothing, the depth back-projects onto the box surfaces, labels and
instances agree with the scene."""

from __future__ import annotations

import math

import numpy as np
import pytest

from semloc.geometry.camera import backproject
from semloc.sim import SimConfig
from semloc.sim.catalog import label_of
from semloc.sim.dataset import plan_dataset, room_of
from semloc.sim.render import Camera, geometry, render, render_reference
from semloc.sim.scene import Room, SceneObject
from semloc.sim.sensor import sense_depth
from semloc.sim.trajectory import look, trajectory

CAM = Camera()
WALL, FLOOR, CEILING = label_of("wall"), label_of("floor"), label_of("ceiling")
TABLE = label_of("table")


def _room(objects: list[SceneObject], kind: str = "office") -> Room:
    return Room(kind, np.array([4.0, 4.0, 3.0]), objects)


def _box(center, size, yaw=0.0, uid=7, label=TABLE) -> SceneObject:
    return SceneObject(uid, label, np.array(center, float), np.array(size, float), yaw)


def test_camera_intrinsics_default_to_an_xtion():
    assert CAM.intrinsics() == {
        "width": 640, "height": 480, "fx": 570.3, "fy": 570.3, "cx": 319.5, "cy": 239.5
    }  # fmt: skip


def test_look_builds_an_optical_frame():
    pose = look(np.array([1.0, 2.0, 1.5]), math.pi / 2, 0.0)
    R = pose[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 2], [0, 1, 0])  # forward = +y
    assert np.allclose(R[:, 0], [1, 0, 0])  # right = +x
    assert np.allclose(R[:, 1], [0, 0, -1])  # down = -z


def test_hand_placed_box_lands_on_the_expected_pixels_and_depths():
    # box x 1.5..2.5, y 2.5..3.5, z 0.5..1.5; camera at (2, 0.5, 1) looking along +y
    room = _room([_box([2.0, 3.0, 1.0], [1.0, 1.0, 1.0])])
    out = render(geometry(room), look(np.array([2.0, 0.5, 1.0]), math.pi / 2, 0.0))
    # the front face y = 2.5 is 2 m away; x = 2 +- 0.5 projects to u = 319.5 +- 570.3/4
    u_lo, u_hi = 319.5 - 570.3 * 0.25, 319.5 + 570.3 * 0.25  # 176.925, 462.075
    v_lo, v_hi = 239.5 - 570.3 * 0.25, 239.5 + 570.3 * 0.25  # z = 1.5 and z = 0.5
    assert math.ceil(u_lo) == 177 and math.floor(u_hi) == 462
    assert out.labels[240, 177] == TABLE and out.labels[240, 462] == TABLE
    assert out.labels[240, 176] == WALL and out.labels[240, 463] == WALL
    assert out.labels[97, 320] == TABLE and out.labels[96, 320] == WALL
    assert out.labels[382, 320] == TABLE and out.labels[383, 320] == WALL
    assert math.ceil(v_lo) == 97 and math.floor(v_hi) == 382
    assert out.instances[240, 320] == 7 and out.instances[240, 100] == 0
    assert out.depth[240, 320] == pytest.approx(2.0, abs=1e-5)
    assert out.depth[240, 100] == pytest.approx(3.5, abs=1e-5)  # the far wall, y = 4
    # the bottom row: the floor, 1 m below the camera, at depth fy / (479 - cy)
    assert out.labels[479, 20] == FLOOR
    assert out.depth[479, 20] == pytest.approx(570.3 / (479 - 239.5), abs=1e-4)
    assert out.labels[0, 20] == WALL or out.labels[0, 20] == CEILING
    # normals face the camera: the box's front face points to -y
    assert np.allclose(out.normals[240, 320], [0, -1, 0])
    assert out.incidence[240, 320] == pytest.approx(1.0, abs=1e-3)


def test_culling_and_the_reference_agree_with_the_fast_path(small_config):
    config = SimConfig(rooms=3, seed=3)
    for i, plan in enumerate(plan_dataset(config)):
        room = room_of(config, plan)
        g = geometry(room)
        rng = np.random.default_rng(i)
        for pose in trajectory(room, "loop", 3, rng):
            fast = render(g, pose)
            slow = render(g, pose, cull=False)
            assert np.array_equal(fast.surface, slow.surface)
            assert np.array_equal(fast.depth, slow.depth)
            px = np.stack([rng.integers(0, 640, 60), rng.integers(0, 480, 60)], axis=1)
            d_ref, s_ref = render_reference(g, pose, px)
            assert np.array_equal(s_ref, fast.surface[px[:, 1], px[:, 0]])
            assert np.allclose(d_ref, fast.depth[px[:, 1], px[:, 0]], atol=1e-4)


def test_depth_back_projects_onto_a_rotated_box():
    yaw = 0.5
    box = _box([2.0, 2.6, 0.6], [1.2, 0.8, 1.2], yaw=yaw)
    room = _room([box])
    pose = look(np.array([0.8, 0.4, 1.5]), math.radians(55), math.radians(20))
    out = render(geometry(room), pose)
    depth = sense_depth(out, None)  # noise-free, rounded to millimetres
    on_box = (out.instances == 7) & (depth > 0)
    assert on_box.sum() > 5000
    masked = np.where(on_box, depth, 0).astype(np.uint16)
    pts, _ = backproject(masked, 1000.0, CAM.intrinsics(), pose)
    c, s = math.cos(yaw), math.sin(yaw)
    d = pts - box.center
    local = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=1)
    # on the surface: inside the box, and on (at least) one of its faces
    gap = box.size / 2 - np.abs(local)
    assert (gap > -2e-3).all()
    assert (gap.min(axis=1) < 2e-3).all()
    # the structure's points lie on the walls, floor or ceiling
    rest = (out.instances == 0) & (depth > 0)
    pts, _ = backproject(np.where(rest, depth, 0).astype(np.uint16), 1000.0, CAM.intrinsics(), pose)
    dist = np.minimum(np.abs(pts), np.abs(pts - room.size)).min(axis=1)
    assert dist.max() < 3e-3


def test_labels_and_instances_agree_with_the_scene():
    config = SimConfig(rooms=2, seed=5)
    for plan in plan_dataset(config):
        room = room_of(config, plan)
        g = geometry(room)
        by_uid = {o.uid: o.label for o in room.objects}
        for pose in trajectory(room, "side", 2, np.random.default_rng(1)):
            out = render(g, pose)
            inst, lab = out.instances.ravel(), out.labels.ravel()
            assert set(np.unique(lab[inst == 0])) <= {WALL, FLOOR, CEILING}
            for uid in np.unique(inst[inst > 0]):
                assert set(np.unique(lab[inst == uid])) == {by_uid[int(uid)]}
            assert out.labels.dtype == np.uint8 and out.instances.dtype == np.uint16
            assert np.isfinite(out.depth).all() and (out.depth > 0).all()
            assert out.albedo.shape == (480, 640, 3)
            assert 0.0 <= out.albedo.min() and out.albedo.max() <= 1.0


def test_objects_carry_texture():
    """A wood-grained or fabric object shows more than one colour (not flat shading)."""
    room = _room([_box([2.0, 2.5, 0.4], [1.4, 0.8, 0.75], uid=3)])
    room.objects[0].color[:] = (150, 100, 60)
    out = render(geometry(room), look(np.array([2.0, 0.4, 1.5]), math.pi / 2, math.radians(25)))
    front = (out.instances == 3) & (out.face == 3)  # the -y face, seen head-on
    assert front.sum() > 1000
    assert out.albedo[front].std(axis=0).max() > 0.01
