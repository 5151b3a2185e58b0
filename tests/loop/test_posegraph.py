"""The pose graph: g2o round trip, a square closed by one loop, a false loop rejected."""

from __future__ import annotations

import numpy as np
import pytest

from semloc.errors import FormatError
from semloc.geometry import rigid, so3_exp
from semloc.loop.posegraph import (
    Edge,
    GraphConfig,
    PoseGraph,
    odometry_graph,
    optimise,
    read_g2o,
    write_g2o,
)

pytest.importorskip("gtsam", reason="the pose graph needs semloc[loop] (gtsam)")


def _square(side: float = 4.0, step: float = 0.1) -> np.ndarray:
    """True poses round a square, counter-clockwise, back to the start (N, 4, 4)."""
    corners = [(0, 0), (side, 0), (side, side), (0, side)]
    out = []
    per = round(side / step)
    for k, (x, y) in enumerate(corners):
        yaw = k * np.pi / 2
        d = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        R = so3_exp(np.array([0.0, 0.0, yaw]))
        out += [rigid(R, np.array([x, y, 0.0]) + d * step * i) for i in range(per)]
    out.append(np.eye(4))
    return np.stack(out)


def _drift(truth: np.ndarray, bias_deg: float = 0.08, seed: int = 0) -> np.ndarray:
    """Odometry with a known heading bias (degrees per step) and a little noise."""
    rng = np.random.default_rng(seed)
    odo = [truth[0]]
    for i in range(1, len(truth)):
        step = np.linalg.inv(truth[i - 1]) @ truth[i]
        yaw = np.radians(bias_deg + rng.normal(0, 0.05))
        noise = rigid(so3_exp(np.array([0.0, 0.0, yaw])), rng.normal(0, 0.003, 3))
        odo.append(odo[-1] @ step @ noise)
    return np.stack(odo)


def _ate(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est[:, :3, 3] - truth[:, :3, 3]) ** 2, axis=1))))


LOOP_INFO = np.diag([1 / np.radians(0.5) ** 2] * 3 + [1 / 0.02**2] * 3)


def test_square_closed_by_one_loop_gets_straighter():
    truth = _square()
    odo = _drift(truth)
    graph = odometry_graph(odo)
    n = len(odo) - 1
    graph.edges.append(Edge(0, n, np.linalg.inv(truth[0]) @ truth[n], LOOP_INFO, "loop"))
    before = _ate(odo, truth)
    res = optimise(graph)
    after = _ate(res.poses, truth)
    assert before > 0.2  # the drift is real: 12.8 degrees over the square
    assert after < 0.5 * before
    assert not res.rejected[0]
    np.testing.assert_allclose(res.poses[0], odo[0], atol=1e-6)  # node 0 held fixed
    # the loop is met: last pose back near the first
    assert np.linalg.norm(res.poses[n, :3, 3] - res.poses[0, :3, 3]) < 0.05


def test_a_false_loop_is_rejected(kernel="cauchy"):
    truth = _square()
    odo = _drift(truth)
    n = len(odo) - 1
    graph = odometry_graph(odo)
    graph.edges.append(Edge(0, n, np.linalg.inv(truth[0]) @ truth[n], LOOP_INFO, "loop"))
    good = optimise(graph, GraphConfig(kernel=kernel))
    # a wrong loop: opposite corners of the square (5.7 m apart) claimed to be one place
    graph.edges.append(Edge(40, 120, np.eye(4), LOOP_INFO, "loop"))
    res = optimise(graph, GraphConfig(kernel=kernel))
    assert res.rejected.tolist() == [False, True]
    assert _ate(res.poses, truth) < 0.5 * _ate(odo, truth)
    assert _ate(res.poses, truth) == pytest.approx(_ate(good.poses, truth), abs=0.02)


def test_without_a_kernel_the_false_loop_wrecks_the_map():
    # the same graph without robustness: the check above is not vacuous
    truth = _square()
    odo = _drift(truth)
    n = len(odo) - 1
    graph = odometry_graph(odo)
    graph.edges.append(Edge(0, n, np.linalg.inv(truth[0]) @ truth[n], LOOP_INFO, "loop"))
    graph.edges.append(Edge(40, 120, np.eye(4), LOOP_INFO, "loop"))
    res = optimise(graph, GraphConfig(kernel="none", drop_rejected=False))
    assert _ate(res.poses, truth) > _ate(odo, truth)


def test_g2o_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    nodes = np.stack([
        rigid(so3_exp(rng.normal(0, 1, 3)), rng.normal(0, 2, 3)) for _ in range(6)
    ])  # fmt: skip
    graph = odometry_graph(nodes)
    A = rng.normal(size=(6, 6))
    info = A @ A.T + 6 * np.eye(6)  # a full, asymmetric-order information
    graph.edges.append(Edge(1, 4, nodes[1] @ nodes[4], info, "loop"))
    path = tmp_path / "graph.g2o"
    write_g2o(path, graph)
    text = path.read_text().splitlines()
    assert sum(line.startswith("VERTEX_SE3:QUAT ") for line in text) == 6
    assert sum(line.startswith("EDGE_SE3:QUAT ") for line in text) == 6
    back = read_g2o(path)
    np.testing.assert_allclose(back.nodes, graph.nodes, atol=1e-8)
    assert [(e.i, e.j, e.kind) for e in back.edges] == [(e.i, e.j, e.kind) for e in graph.edges]
    for a, b in zip(back.edges, graph.edges):
        np.testing.assert_allclose(a.pose, b.pose, atol=1e-8)
        np.testing.assert_allclose(a.information, b.information, rtol=1e-8)


def test_g2o_information_is_in_g2o_order(tmp_path):
    # rotation variance 1/4 rad^2 and translation 1/100 m^2: g2o lists translation first
    info = np.diag([4.0, 4.0, 4.0, 100.0, 100.0, 100.0])
    graph = PoseGraph(np.stack([np.eye(4), np.eye(4)]), [Edge(0, 1, np.eye(4), info, "odometry")])
    path = tmp_path / "g.g2o"
    write_g2o(path, graph)
    edge = next(line for line in path.read_text().splitlines() if line.startswith("EDGE"))
    upper = [float(v) for v in edge.split()[10:]]
    assert upper[0] == 100.0 and upper[6] == 100.0 and upper[11] == 100.0  # x, y, z
    assert upper[15] == 4.0 and upper[18] == 4.0 and upper[20] == 4.0  # rotation


def test_gtsam_reads_our_g2o(tmp_path):
    import gtsam

    truth = _square(2.0, 0.5)
    graph = odometry_graph(truth)
    A = np.random.default_rng(1).normal(size=(6, 6))
    info = A @ A.T + np.eye(6)
    graph.edges.append(Edge(0, 5, np.linalg.inv(truth[0]) @ truth[5], info, "loop"))
    path = tmp_path / "g.g2o"
    write_g2o(path, graph)
    g, initial = gtsam.readG2o(str(path), True)
    assert initial.size() == len(truth) and g.size() == len(truth)
    np.testing.assert_allclose(initial.atPose3(3).matrix(), truth[3], atol=1e-7)
    # GTSAM takes our information back in its own (rotation-first) order
    R = g.at(g.size() - 1).noiseModel().R()
    np.testing.assert_allclose(R.T @ R, info, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0", "expected 9 fields"),
        ("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 2", "not unit"),
        ("VERTEX_SE3:QUAT 0 0 0 x 0 0 0 1", "could not convert"),
    ],
)
def test_malformed_g2o_names_the_line(tmp_path, line, message):
    path = tmp_path / "bad.g2o"
    path.write_text("# comment\n" + line + "\n")
    with pytest.raises(FormatError, match=f"line 2: .*{message}"):
        read_g2o(path)


def test_g2o_edge_to_a_missing_vertex(tmp_path):
    path = tmp_path / "bad.g2o"
    info = " ".join(["1"] + ["0"] * 20)
    path.write_text("VERTEX_SE3:QUAT 0 0 0 0 0 0 0 1\nEDGE_SE3:QUAT 0 5 0 0 0 0 0 0 1 " + info)
    with pytest.raises(FormatError, match="not in the file"):
        read_g2o(path)
