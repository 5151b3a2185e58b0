"""PLY reading and writing: round trips, malformed files, atomic writes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from semloc.errors import FormatError
from semloc.io.ply import Cloud, read_ply, write_cloud, write_ply


def _cloud(n: int = 50, seed: int = 0):
    rng = np.random.default_rng(seed)
    points = rng.normal(size=(n, 3)).astype(np.float32).astype(np.float64)
    colors = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    props = {
        "label": rng.integers(0, 38, n).astype(np.uint8),
        "instance": rng.integers(-5, 100000, n).astype(np.int32),
        "confidence": rng.random(n).astype(np.float32),
    }
    return points, colors, props


@pytest.mark.parametrize("binary", [True, False])
def test_round_trip_with_extra_properties(tmp_path, binary):
    points, colors, props = _cloud()
    path = tmp_path / "c.ply"
    write_ply(path, points, colors, props, binary=binary)
    head = path.read_bytes()[:60]
    assert (b"binary_little_endian" in head or b"binary_big_endian" in head) == binary
    assert (b"format ascii" in head) == (not binary)
    cloud = read_ply(path, require=("label", "confidence"))
    assert len(cloud) == 50
    assert cloud.points.dtype == np.float64 and cloud.points.shape == (50, 3)
    np.testing.assert_array_equal(cloud.points, points)  # float32-exact values
    np.testing.assert_array_equal(cloud.colors, colors)
    assert cloud.colors.dtype == np.uint8
    assert set(cloud.properties) == {"label", "instance", "confidence"}
    assert cloud.properties["label"].dtype == np.uint8
    assert cloud.properties["instance"].dtype == np.int32
    assert cloud.properties["confidence"].dtype == np.float32
    for k, v in props.items():
        np.testing.assert_array_equal(cloud.properties[k], v)


def test_no_colors_and_f8_points(tmp_path):
    pts = np.array([[0.1, 0.2, 0.3], [1e-9, -7.25, 123456.789]])
    write_ply(tmp_path / "c.ply", pts, point_dtype="f8")
    cloud = read_ply(tmp_path / "c.ply")
    assert cloud.colors is None and cloud.properties == {}
    np.testing.assert_array_equal(cloud.points, pts)


def test_write_cloud_round_trip(tmp_path):
    points, colors, props = _cloud(7, seed=3)
    write_cloud(tmp_path / "a.ply", Cloud(points, colors, props), binary=False)
    back = read_ply(tmp_path / "a.ply")
    np.testing.assert_array_equal(back.points, points)
    np.testing.assert_array_equal(back.properties["instance"], props["instance"])


def test_property_length_mismatch_raises(tmp_path):
    with pytest.raises(ValueError, match="label"):
        write_ply(tmp_path / "c.ply", np.zeros((3, 3)), properties={"label": np.zeros(2)})
    assert not (tmp_path / "c.ply").exists()


finite32 = st.floats(-1e6, 1e6, allow_nan=False, width=32)


@settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    points=hnp.arrays(np.float32, st.tuples(st.integers(1, 40), st.just(3)), elements=finite32),
    binary=st.booleans(),
    label_dtype=st.sampled_from([np.uint8, np.int32, np.uint16]),
    data=st.data(),
)
def test_round_trip_property(tmp_path, points, binary, label_dtype, data):
    n = len(points)
    info = np.iinfo(label_dtype)
    labels = data.draw(
        hnp.arrays(label_dtype, n, elements=st.integers(int(info.min), min(int(info.max), 2**20)))
    )
    conf = data.draw(hnp.arrays(np.float32, n, elements=st.floats(0, 1, width=32)))
    colors = data.draw(hnp.arrays(np.uint8, (n, 3)))
    path = tmp_path / f"p{'b' if binary else 'a'}.ply"
    write_ply(
        path, points.astype(np.float64), colors, {"label": labels, "conf": conf}, binary=binary
    )
    cloud = read_ply(path, require=("label",))
    np.testing.assert_array_equal(cloud.points, points.astype(np.float64))
    np.testing.assert_array_equal(cloud.colors, colors)
    np.testing.assert_array_equal(cloud.properties["label"], labels)
    assert cloud.properties["label"].dtype == label_dtype
    np.testing.assert_array_equal(cloud.properties["conf"], conf)


# ---------------------------------------------------------------- malformed files


def _assert_format_error(path: Path, *match: str, **kw) -> FormatError:
    with pytest.raises(FormatError) as err:
        read_ply(path, **kw)
    msg = str(err.value)
    assert str(path) in msg
    assert err.value.path == str(path)
    for m in match:
        assert m in msg, msg
    return err.value


@pytest.mark.parametrize("keep", [0.5, 0.9, -1])
def test_truncated_binary(tmp_path, keep):
    points, colors, props = _cloud(100)
    good = tmp_path / "good.ply"
    write_ply(good, points, colors, props)
    data = good.read_bytes()
    cut = len(data) - 1 if keep == -1 else int(len(data) * keep)
    bad = tmp_path / "cut.ply"
    bad.write_bytes(data[:cut])
    _assert_format_error(bad, "not a readable PLY")
    assert len(read_ply(good)) == 100  # the uncut file is fine


def test_truncated_ascii(tmp_path):
    points, colors, props = _cloud(30)
    good = tmp_path / "good.ply"
    write_ply(good, points, colors, props, binary=False)
    text = good.read_text()
    bad = tmp_path / "cut.ply"
    bad.write_text(text[: len(text) * 2 // 3])
    _assert_format_error(bad)


def test_garbage_bytes(tmp_path):
    bad = tmp_path / "garbage.ply"
    bad.write_bytes(bytes(range(256)) * 4)
    _assert_format_error(bad, "not a readable PLY")


def test_header_only(tmp_path):
    bad = tmp_path / "header.ply"
    bad.write_text("ply\nformat ascii 1.0\nend_header\n")
    _assert_format_error(bad, "vertex")


def test_header_promises_vertices_body_missing(tmp_path):
    bad = tmp_path / "nobody.ply"
    bad.write_text(
        "ply\nformat binary_little_endian 1.0\nelement vertex 10\n"
        "property float x\nproperty float y\nproperty float z\nend_header\n"
    )
    _assert_format_error(bad)


def test_missing_xyz(tmp_path):
    bad = tmp_path / "noz.ply"
    bad.write_text(
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n"
        "end_header\n0 0\n1 1\n"
    )
    _assert_format_error(bad, "z")


def test_missing_required_label(tmp_path):
    path = tmp_path / "nolabel.ply"
    write_ply(path, np.zeros((4, 3)), properties={"confidence": np.ones(4, np.float32)})
    err = _assert_format_error(path, "label", require=("label",))
    assert "confidence" in str(err)  # says what was found
    assert len(read_ply(path)) == 4  # fine when label is not required


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_coordinates(tmp_path, value):
    pts = np.zeros((6, 3))
    pts[2, 1] = value
    pts[4, 0] = value
    path = tmp_path / "nan.ply"
    write_ply(path, pts)
    _assert_format_error(path, "2 vertices", "NaN/inf", "vertex 2")


def test_empty_cloud(tmp_path):
    path = tmp_path / "empty.ply"
    write_ply(path, np.zeros((0, 3)), properties={"label": np.zeros(0, np.uint8)})
    _assert_format_error(path, "empty")


def test_file_not_found(tmp_path):
    _assert_format_error(tmp_path / "missing.ply", "not found")


def test_directory_is_not_a_file(tmp_path):
    _assert_format_error(tmp_path, "not found")


# ---------------------------------------------------------------- atomic write


def test_failed_write_keeps_old_file_and_leaves_no_temp(tmp_path, monkeypatch):
    from plyfile import PlyData

    path = tmp_path / "cloud.ply"
    write_ply(path, np.ones((3, 3)))
    before = path.read_bytes()

    def boom(self, stream):
        stream.write(b"partial garbage")
        raise OSError("disk full")

    monkeypatch.setattr(PlyData, "write", boom)
    with pytest.raises(OSError, match="disk full"):
        write_ply(path, np.zeros((5, 3)))
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply"]


def test_failed_first_write_creates_nothing(tmp_path, monkeypatch):
    from plyfile import PlyData

    def boom(self, stream):
        raise RuntimeError("no")

    monkeypatch.setattr(PlyData, "write", boom)
    with pytest.raises(RuntimeError):
        write_ply(tmp_path / "sub" / "cloud.ply", np.zeros((5, 3)))
    assert list((tmp_path / "sub").iterdir()) == []


def test_write_replaces_existing(tmp_path):
    path = tmp_path / "cloud.ply"
    write_ply(path, np.ones((3, 3)))
    write_ply(path, np.zeros((5, 3)))
    assert len(read_ply(path)) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cloud.ply"]


def test_a_header_declaring_fewer_vertices_than_the_body_holds(tmp_path):

    path = tmp_path / "c.ply"
    pts = np.random.default_rng(0).random((50, 3))
    write_ply(path, pts, None, {"label": np.ones(50, np.uint8)})
    body = path.read_bytes()
    assert len(read_ply(path).points) == 50
    path.write_bytes(body + b"\n")  # a newline of padding some writers add: fine
    assert len(read_ply(path).points) == 50
    path.write_bytes(body.replace(b"element vertex 50", b"element vertex 10"))
    with pytest.raises(FormatError, match="after the elements the header declares") as err:
        read_ply(path)
    assert str(path) in str(err.value)
