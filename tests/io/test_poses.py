"""TUM trajectories and quaternion -> rotation matrix."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.errors import FormatError
from semloc.io.poses import quat_to_matrix, read_tum

S = np.sqrt(0.5)


def test_read_tum_good_file(tmp_path):
    path = tmp_path / "poses.txt"
    path.write_text(
        "# timestamp tx ty tz qx qy qz qw\n"
        "\n"
        f"1.5 1 2 3 0 0 0 1\n"
        f"  2.5\t-1 0.25 0   0 0 {S} {S}  \n"
        "# trailing comment\n"
        "3.0 0 0 0 0 0 0 1.004\n"  # within the default 1e-2 tolerance
    )
    rows = read_tum(path)
    assert rows.shape == (3, 8) and rows.dtype == np.float64
    np.testing.assert_array_equal(rows[0], [1.5, 1, 2, 3, 0, 0, 0, 1])
    np.testing.assert_allclose(rows[1], [2.5, -1, 0.25, 0, 0, 0, S, S])
    assert rows[2, 7] == 1.004


def test_read_tum_empty_file(tmp_path):
    (tmp_path / "p.txt").write_text("# only a comment\n")
    assert read_tum(tmp_path / "p.txt").shape == (0, 8)


@pytest.mark.parametrize(
    "line,match",
    [
        ("1 0 0 0 0 0 0 2", "quaternion norm is 2.0000"),
        ("1 0 0 0 0 0 0 0.9", "quaternion norm is 0.9000"),
        ("1 0 0 0 0 0 0 0", "quaternion norm"),
        ("1 0 0 0 0 0 1", "expected 8 numbers, found 7"),
        ("1 0 0 0 0 0 0 1 9", "expected 8 numbers, found 9"),
        ("1 0 0 x 0 0 0 1", "not a number"),
        ("1 0 nan 0 0 0 0 1", "non-finite"),
        ("1 0 0 inf 0 0 0 1", "non-finite"),
    ],
)
def test_read_tum_bad_line_names_line(tmp_path, line, match):
    path = tmp_path / "poses.txt"
    path.write_text("# header\n0 0 0 0 0 0 0 1\n\n" + line + "\n0 0 0 0 0 0 0 1\n")
    with pytest.raises(FormatError, match=match) as err:
        read_tum(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: line 4:")


def test_read_tum_tolerance_is_configurable(tmp_path):
    path = tmp_path / "p.txt"
    path.write_text("0 0 0 0 0 0 0 1.05\n")
    with pytest.raises(FormatError, match="line 1"):
        read_tum(path)
    assert read_tum(path, unit_tol=0.1).shape == (1, 8)


def test_read_tum_missing(tmp_path):
    with pytest.raises(FormatError, match="not found"):
        read_tum(tmp_path / "none.txt")


def test_identity():
    np.testing.assert_array_equal(quat_to_matrix(np.array([0.0, 0, 0, 1])), np.eye(3))


def test_hand_cases():
    # 90 degrees about z: x -> y, y -> -x
    rz = quat_to_matrix([0, 0, S, S])
    np.testing.assert_allclose(rz, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rz @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    # 180 degrees about x
    np.testing.assert_allclose(quat_to_matrix([1, 0, 0, 0]), np.diag([1, -1, -1]), atol=1e-15)
    # 90 degrees about y: z -> x
    ry = quat_to_matrix([0, S, 0, S])
    np.testing.assert_allclose(ry @ [0, 0, 1], [1, 0, 0], atol=1e-15)
    # a non-unit quaternion is normalised first
    np.testing.assert_allclose(quat_to_matrix([0, 0, 3, 3]), rz, atol=1e-15)


def test_batched_shape():
    q = np.array([[[0, 0, 0, 1], [0, 0, S, S]]] * 3)
    r = quat_to_matrix(q)
    assert r.shape == (3, 2, 3, 3)
    np.testing.assert_allclose(r[1, 1], quat_to_matrix([0, 0, S, S]))


@given(
    hnp.arrays(np.float64, 4, elements=st.floats(-1, 1)).filter(lambda q: np.linalg.norm(q) > 1e-3)
)
def test_proper_rotation(q):
    r = quat_to_matrix(q)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(quat_to_matrix(-q), r, atol=1e-12)  # q and -q: same rotation
    # the rotation axis (x, y, z) is fixed by the rotation
    axis = q[:3]
    np.testing.assert_allclose(r @ axis, axis, atol=1e-12)


@given(st.floats(-np.pi, np.pi), st.integers(0, 2))
def test_axis_angle(theta, k):
    q = np.zeros(4)
    q[k] = np.sin(theta / 2)
    q[3] = np.cos(theta / 2)
    c, s = np.cos(theta), np.sin(theta)
    i, j = (k + 1) % 3, (k + 2) % 3
    expected = np.eye(3)
    expected[i, i] = expected[j, j] = c
    expected[j, i], expected[i, j] = s, -s
    np.testing.assert_allclose(quat_to_matrix(q), expected, atol=1e-12)
