"""`semloc import rtabmap-db`: databases built after RTAB-Map's schema, three versions."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from PIL import Image
from rtabmap_db_builder import INTR, build, rvl_encode

from semloc.cli.app import main
from semloc.errors import FormatError
from semloc.importers.rtabmap_db import decode_rvl, parse_calibration, uncompress_data
from semloc.io.ply import read_ply
from semloc.io.poses import quat_to_matrix, read_tum
from semloc.io.scan import check_scan


def _import(tmp_path, capsys, db, *args):
    out = tmp_path / "scan"
    rc = main(["import", "rtabmap-db", str(db), str(out), "--json", *args])
    cap = capsys.readouterr()
    return rc, out, cap


def _poses(out):
    got = read_tum(out / "poses.txt")
    T = np.tile(np.eye(4), (len(got), 1, 1))
    for k, row in enumerate(got):
        T[k, :3, :3] = quat_to_matrix(row[4:8])
        T[k, :3, 3] = row[1:4]
    return got[:, 0], T


@pytest.mark.parametrize(
    ("version", "codec"), [("0.20.16", "rvl"), ("0.20.16", "png"), ("0.17.0", "png")]
)
def test_every_field_of_an_optimised_database(tmp_path, capsys, version, codec):
    db = tmp_path / "rtabmap.db"
    truth = build(db, version, depth_codec=codec)
    rc, out, cap = _import(tmp_path, capsys, db, "--voxel", "0", "--links")
    assert rc == 0, cap.err
    assert check_scan(out) == []
    doc = json.loads(cap.out)
    assert doc["frames"] == 3 and doc["skipped"] == 0 and doc["cloud"] == "depth"
    scan = json.loads((out / "scan.json").read_text())
    assert scan["source"]["database_version"] == version
    assert scan["source"]["poses"] == "optimised"
    assert scan["source"]["node_ids"] == [1, 2, 10]
    assert scan["intrinsics"] == INTR and scan["depth_scale"] == 1000.0
    stamps, T = _poses(out)
    np.testing.assert_allclose(stamps, [100.0, 101.0, 102.0])
    for k, nid in enumerate((1, 2, 10)):
        want = truth["opt"][nid] @ truth["L"]
        np.testing.assert_allclose(T[k], want, atol=2e-6)
        assert (out / "rgb" / f"{k:06d}.jpg").read_bytes() == truth["jpeg"][nid]
        d = np.asarray(Image.open(out / "depth" / f"{k:06d}.png"))
        np.testing.assert_array_equal(d, truth["depth"][nid])
    n_valid = sum(int((truth["depth"][n] > 0).sum()) for n in (1, 2, 10))
    assert doc["points"] == n_valid == len(read_ply(out / "cloud.ply").points)
    links = json.loads((out / "links.json").read_text())["links"]
    assert [(li["from"], li["to"], li["type"]) for li in links] == [
        (1, 2, "neighbor"),
        (2, 10, "neighbor"),
        (10, 1, "global_closure"),
    ]
    want = np.linalg.inv(truth["odom"][1]) @ truth["odom"][2]
    np.testing.assert_allclose(links[0]["transform"], want, atol=2e-6)


def test_old_schema_without_optimised_poses_uses_odometry_and_warns(tmp_path, capsys, caplog):
    """0.11.0: Links with variances, no Admin.opt_* columns, 16-float calibration
    without the image size (taken from the image)."""
    db = tmp_path / "old.db"
    truth = build(db, "0.11.0", ids=(3, 20))
    rc, out, cap = _import(tmp_path, capsys, db, "--links")
    assert rc == 0, cap.err
    assert any("no optimised poses" in r.getMessage() for r in caplog.records)
    scan = json.loads((out / "scan.json").read_text())
    assert scan["source"]["poses"] == "odometry" and scan["intrinsics"] == INTR
    _, T = _poses(out)
    np.testing.assert_allclose(T[1], truth["odom"][20] @ truth["L"], atol=2e-6)
    assert len(json.loads((out / "links.json").read_text())["links"]) == 2


def test_nodes_without_depth_are_skipped_and_counted(tmp_path, capsys):
    db = tmp_path / "r.db"
    build(db, drop_depth=(2,))
    rc, out, cap = _import(tmp_path, capsys, db)
    assert rc == 0, cap.err
    doc = json.loads(cap.out)
    assert doc["frames"] == 2 and doc["skipped_by_reason"] == {"no_depth": 1}
    assert json.loads((out / "scan.json").read_text())["source"]["node_ids"] == [1, 10]


@pytest.mark.parametrize("version", ["0.9.0", "0.24.1", "1.0.0", "banana"])
def test_unknown_schema_versions_are_one_line(tmp_path, capsys, version):
    db = tmp_path / "v.db"
    build(db)
    con = sqlite3.connect(db)
    con.execute("UPDATE Admin SET version = ?", (version,))
    con.commit()
    con.close()
    rc, out, cap = _import(tmp_path, capsys, db)
    err = cap.err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and version in err[0] and "v.db" in err[0]
    assert not out.exists()


def test_not_a_database_and_not_rtabmap(tmp_path, capsys):
    bad = tmp_path / "bad.db"
    bad.write_bytes(b"not sqlite at all" * 10)
    rc, _, cap = _import(tmp_path, capsys, bad)
    assert rc == 1 and "not an SQLite database" in cap.err and len(cap.err.splitlines()) == 1
    other = tmp_path / "other.db"
    sqlite3.connect(other).execute("CREATE TABLE t (x)").connection.commit()
    rc, _, cap = _import(tmp_path, capsys, other)
    assert rc == 1 and "not an RTAB-Map database" in cap.err
    rc, _, cap = _import(tmp_path, capsys, tmp_path / "missing.db")
    assert rc == 1 and "not found" in cap.err


def test_corrupt_blobs_name_the_node(tmp_path, capsys):
    db = tmp_path / "c.db"
    build(db, depth_codec="rvl")
    con = sqlite3.connect(db)
    con.execute("UPDATE Data SET depth = ? WHERE id = 2", (b"DEPTHRVL" + b"\x10\x00\x00\x00" * 3,))
    con.commit()
    rc, _, cap = _import(tmp_path, capsys, db)
    assert rc == 1 and "node 2" in cap.err and len(cap.err.strip().splitlines()) == 1
    con.execute("UPDATE Data SET calibration = ? WHERE id = 2", (b"\x00" * 7,))
    con.commit()
    rc, _, cap = _import(tmp_path, capsys, db)
    assert rc == 1 and "node 2" in cap.err and "calibration" in cap.err


def test_float_depth_images_in_metres(tmp_path):
    """A 32FC1 depth (metres) is stored by OpenCV as an 8-bit BGRA PNG."""
    import io

    from semloc.importers.rtabmap_db import decode_depth

    metres = np.array([[0.0, 1.25], [2.5, np.nan]], np.float32)
    bgra = metres.view(np.uint8).reshape(2, 2, 4)
    buf = io.BytesIO()
    Image.fromarray(bgra[..., [2, 1, 0, 3]], "RGBA").save(buf, format="PNG")
    mm = decode_depth(buf.getvalue(), tmp_path / "x.db", "node 1")
    np.testing.assert_array_equal(mm, [[0, 1250], [2500, 0]])


@settings(max_examples=60, deadline=None)
@given(arrays(np.uint16, st.tuples(st.integers(1, 9), st.integers(1, 9))))
def test_rvl_round_trip(depth):
    got = decode_rvl(rvl_encode(depth), Path("x"), "d")
    np.testing.assert_array_equal(got, depth)


def test_rvl_hand_computed():
    # 1 zero, then 2 non-zeros 3 and 1: values 1, 2, zigzag(3) = 6, zigzag(-2) = 3
    # nibbles: 1, 2, 6, 3 (each fits in 3 bits), padded to 8 in one word
    word = 0x12630000
    blob = b"DEPTHRVL" + np.array([3, 1], "<u4").tobytes() + np.array([word], "<u4").tobytes()
    np.testing.assert_array_equal(decode_rvl(blob, Path("x"), "d"), [[0, 3, 1]])


def test_calibration_versions_parse_the_same_camera():
    from rtabmap_db_builder import camera_model_blob, float_calibration_blob, local_transform

    L = local_transform()
    path = Path("x.db")
    for version, blob in (
        ((0, 20, 16), camera_model_blob(INTR, L)),
        ((0, 17, 0), float_calibration_blob(INTR, L, True)),
        ((0, 11, 0), float_calibration_blob(INTR, L, False)),
    ):
        kind, cams = parse_calibration(blob, version, path, "node 1")
        assert kind == "mono" and len(cams) == 1
        intr, got_L = cams[0]
        assert {k: intr[k] for k in ("fx", "fy", "cx", "cy")} == {
            k: INTR[k] for k in ("fx", "fy", "cx", "cy")
        }
        np.testing.assert_allclose(got_L, L, atol=1e-6)
    with pytest.raises(FormatError, match="floats"):
        parse_calibration(b"\x00" * 40, (0, 17, 0), path, "node 1")
    # 0 x 0 is an unknown size (filled from the image later); NaN is damage
    unknown = float_calibration_blob({**INTR, "width": 0, "height": 0}, L, True)
    _, cams = parse_calibration(unknown, (0, 17, 0), path, "node 1")
    assert (cams[0][0]["width"], cams[0][0]["height"]) == (0, 0)
    with pytest.raises(FormatError, match="image size"):
        bad = float_calibration_blob({**INTR, "width": float("nan"), "height": 480}, L, True)
        parse_calibration(bad, (0, 17, 0), path, "node 1")


def test_uncompress_hand_made():
    import struct
    import zlib

    m = np.arange(6, dtype="<i4")
    blob = zlib.compress(m.tobytes()) + struct.pack("<iii", 1, 6, 4)
    np.testing.assert_array_equal(uncompress_data(blob, Path("x"), "a"), [m])
    with pytest.raises(FormatError, match="bytes for a"):
        uncompress_data(zlib.compress(b"12") + struct.pack("<iii", 1, 6, 4), Path("x"), "a")


def test_a_link_whose_node_id_is_not_an_integer(tmp_path, capsys):
    db = tmp_path / "l.db"
    build(db)
    con = sqlite3.connect(db)
    con.execute("UPDATE Link SET from_id = 'abc'")
    con.commit()
    rc, out, cap = _import(tmp_path, capsys, db, "--links")
    assert rc == 1 and len(cap.err.strip().splitlines()) == 1, cap.err
    assert "Link" in cap.err and "integers" in cap.err and not out.exists()
