"""The matching adapter: a store of submaps, a match with its pose, and the runner-up
test between place groups (two stored submaps of one place are no rivals)."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.describe import describe_cloud
from semloc.geometry import pose_error, rigid, so3_exp, transform
from semloc.loop.recognise import LOOP_MATCH, RecogniseConfig, SubmapStore, recognise
from semloc.matching.config import DEFAULT

UP = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def room(box_room):
    pts, labs = box_room(0, 0.03)  # sunrgbd37: wall 1, floor 2, chair 5, table 7
    place, _ = describe_cloud(pts, labs, "sunrgbd37", scan="a", place="a", up=UP)
    T = rigid(so3_exp(np.array([0.0, 0.0, 0.5])), np.array([1.0, 0.5, 0.0]))
    q = transform(T, pts) + np.random.default_rng(1).normal(0, 0.003, pts.shape)
    query, _ = describe_cloud(q, labs, "sunrgbd37", scan="q", place="q", up=UP)
    return pts, labs, place, q, query, T


def test_empty_store_knows_nothing(room):
    _, labs, _, q, query, _ = room
    store = SubmapStore()
    assert recognise(query, store.labelled_cloud(q, labs), store) is None


def test_a_revisit_is_found_with_its_pose(room):
    pts, labs, place, q, query, T = room
    store = SubmapStore()
    store.add("a", place, store.labelled_cloud(pts, labs), np.eye(4))
    m = recognise(query, store.labelled_cloud(q, labs), store)
    assert m is not None and m.target == "a"
    deg, metres = pose_error(m.pose, np.linalg.inv(T))  # query -> stored
    assert deg < 1.0 and metres < 0.03
    assert m.score > 0.9 and m.pairs > 100
    assert m.document["accepted"] and m.document["match"] == "a"


def test_two_submaps_of_one_place_are_no_rivals(room):
    pts, labs, place, q, query, _ = room
    store = SubmapStore()
    cloud = store.labelled_cloud(pts, labs)
    # the same spot stored twice (two overlapping submaps), in two groups: no rival
    store.add("a", place, cloud, np.eye(4), "g1")
    store.add("b", place, cloud, np.eye(4), "g2")
    m = recognise(query, store.labelled_cloud(q, labs), store)
    assert m is not None and m.rival == 0.0


def test_a_look_alike_elsewhere_is_a_rival(room):
    pts, labs, place, q, query, _ = room
    store = SubmapStore()
    cloud = store.labelled_cloud(pts, labs)
    # the same room again, but 20 m away by odometry: another place that looks the same
    store.add("a", place, cloud, np.eye(4), "g1")
    store.add("b", place, cloud, rigid(np.eye(3), np.array([20.0, 0, 0])), "g2")
    assert recognise(query, store.labelled_cloud(q, labs), store) is None


def test_shared_space_of_a_revisit_and_the_min_shared_gate(room):
    pts, labs, place, q, query, _ = room
    store = SubmapStore()
    store.add("a", place, store.labelled_cloud(pts, labs), np.eye(4))
    m = recognise(query, store.labelled_cloud(q, labs), store)
    # the whole room seen twice: nearly every 0.2 m voxel of one is in the other
    # (voxel boundaries cut a few surface cells differently after the 0.5 rad turn)
    assert m is not None and 0.8 < m.shared <= 1.0
    assert m.document["shared"] == pytest.approx(m.shared, abs=1e-4)

    # the same match, refused when more shared space is asked than the two have
    def asking(share):
        return RecogniseConfig(match=LOOP_MATCH.updated({"accept": {"min_shared": share}}))

    strict = asking(min(1.0, m.shared + 0.01))
    assert recognise(query, store.labelled_cloud(q, labs), store, strict) is None
    loose = asking(m.shared - 0.01)
    assert recognise(query, store.labelled_cloud(q, labs), store, loose) is not None


def test_loop_cli_default_is_the_library_default():
    from semloc.cli.loop import MIN_SHARED

    assert RecogniseConfig().match.accept.min_shared == MIN_SHARED == DEFAULT.accept.min_shared


def test_a_look_alike_the_wall_test_rules_out_is_no_rival(room, monkeypatch):
    """The look-alike 20 m away (above), its alignment contradicted by the wall-through-
    floor test (canned: its walls on the query's open floor): it no longer blocks the
    revisit, in the loop closer's own runner-up test either."""
    from semloc.matching import matcher as matcher_module

    pts, labs, place, q, query, _ = room
    store = SubmapStore()
    cloud_a, cloud_b = store.labelled_cloud(pts, labs), store.labelled_cloud(pts, labs)
    store.add("a", place, cloud_a, np.eye(4), "g1")
    store.add("b", place, cloud_b, rigid(np.eye(3), np.array([20.0, 0, 0])), "g2")
    monkeypatch.setattr(
        matcher_module, "wall_contradiction", lambda s, t, *a: 0.5 if t is cloud_b else 0.0
    )
    m = recognise(query, store.labelled_cloud(q, labs), store)
    assert m is not None and m.target == "a" and m.rival == 0.0
