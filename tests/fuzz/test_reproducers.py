"""The crash sites and absurd values of the hostile-input probe, one minimal reproducer
each: every one must end with exit 1 and one line naming the file (and the line or
field), with no traceback and no warning.
"""

from __future__ import annotations

import json
import struct
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from fuzz_support import SCENE, run_cli
from PIL import Image

from semloc.io.ply import write_ply


def _model(seeds) -> Path:
    pytest.importorskip("onnx", reason="building the test model needs onnx (dev extra)")
    pytest.importorskip("onnxruntime", reason="semloc[onnx] not installed")
    return seeds.onnx_model()


def one_error(rc: int, err: str, *needles: str) -> str:
    """Assert exit 1 with exactly one stderr line holding every needle; return it."""
    lines = err.strip().splitlines()
    assert rc == 1, err
    assert len(lines) == 1, err
    assert lines[0].startswith("semloc: error: "), err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _append_bad_byte(path: Path, line_no: int) -> None:
    """Put the byte 0xff into line ``line_no`` (1-based) of a text file."""
    lines = path.read_bytes().split(b"\n")
    lines[line_no - 1] += b" \xff"
    path.write_bytes(b"\n".join(lines))


# ------------------------------------------------------------- non-UTF-8 bytes


@pytest.mark.parametrize("name", ["rgb.txt", "depth.txt", "groundtruth.txt"])
def test_tum_text_not_utf8(seeds, name):
    src = seeds.copy(seeds.tum)
    _append_bad_byte(src / name, 3)
    rc, _, err = run_cli("import", "tum", src, seeds.work / "out-tum")
    one_error(rc, err, str(src / name), "line 3", "not UTF-8", "0xff")
    assert not (seeds.work / "out-tum").exists()


def test_fuse_poses_not_utf8(seeds):
    scan = seeds.copy(seeds.fuse)
    _append_bad_byte(scan / "poses.txt", 2)
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(scan / "poses.txt"), "line 2", "not UTF-8")
    assert not (scan / "fused.ply").exists()


@pytest.mark.parametrize("name", [f"{SCENE}.txt", "intrinsic/intrinsic_color.txt"])
def test_scannet_text_not_utf8(seeds, name):
    src = seeds.copy(seeds.scannet)
    _append_bad_byte(src / name, 2)
    rc, _, err = run_cli("import", "scannet", src, seeds.work / "out-sn")
    one_error(rc, err, str(src / name), "line 2", "not UTF-8")


def test_check_reports_poses_not_utf8(seeds):
    scan = seeds.copy(seeds.fuse)
    _append_bad_byte(scan / "poses.txt", 2)
    rc, out, err = run_cli("check", scan)
    assert rc == 1 and "Traceback" not in err
    assert f"{scan / 'poses.txt'}: line 2: not UTF-8" in out


# ------------------------------------------------------------------ deep nesting


def test_scan_json_deeply_nested(seeds):
    scan = seeds.copy(seeds.labelled)
    (scan / "scan.json").write_text(
        '{"format": "semloc-scan/1", "name": "n", "sim": ' + "[" * 100_000 + "]" * 100_000 + "}"
    )
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, str(scan / "scan.json"), "nested more than 64 levels")
    rc, out, _ = run_cli("check", scan)
    assert rc == 1 and "nested more than 64 levels" in out


def test_sidecar_deeply_nested(seeds):
    model = _model(seeds)
    sidecar = Path(f"{model}.json")
    good = sidecar.read_text()
    scan = seeds.copy(seeds.segment)
    try:
        sidecar.write_text('{"about": ' + "[" * 50_000 + "]" * 50_000 + "}")
        rc, _, err = run_cli("segment", scan, "--model", f"onnx:{model}")
    finally:
        sidecar.write_text(good)
    one_error(rc, err, str(sidecar), "nested more than 64 levels")


# ----------------------------------------------------------------- huge integers


def test_scan_json_up_huge_integer(seeds):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "scan.json").read_text())
    doc["up"] = [10**400, 0, 1]
    (scan / "scan.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, str(scan / "scan.json"), "'up[0]'", "too large")


def test_place_json_boswp_count_huge_integer(seeds):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "place.json").read_text())
    doc["boswp"] = [[0, 1, 10**400]]
    (scan / "place.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("db", "add", seeds.work / "huge.db", scan)
    one_error(rc, err, str(scan / "place.json"), "'boswp[0][2]'")
    assert not (seeds.work / "huge.db").exists()


def _sidecar_run(seeds, change: dict) -> tuple[int, str, Path]:
    model = _model(seeds)
    sidecar = Path(f"{model}.json")
    good = sidecar.read_text()
    scan = seeds.copy(seeds.segment)
    try:
        sidecar.write_text(json.dumps({**json.loads(good), **change}))
        rc, _, err = run_cli("segment", scan, "--model", f"onnx:{model}")
    finally:
        sidecar.write_text(good)
    assert not list((scan / "semantics").glob("*.npz")) if rc else True
    return rc, err, sidecar


def test_sidecar_std_huge_integer(seeds):
    rc, err, sidecar = _sidecar_run(seeds, {"std": [10**400, 1, 1]})
    one_error(rc, err, str(sidecar), "'std'")


# ------------------------------------------------------------------ wrong types


def test_scan_json_label_set_list(seeds):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "scan.json").read_text())
    doc["label_set"] = ["nyu40"]
    (scan / "scan.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, str(scan / "scan.json"), "'label_set'", "found an array")
    rc, out, _ = run_cli("check", scan)
    assert rc == 1 and "'label_set'" in out


def test_place_json_words_int(seeds):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "place.json").read_text())
    doc["words"] = 34
    (scan / "place.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("db", "add", seeds.work / "words.db", scan)
    one_error(rc, err, str(scan / "place.json"), "'words'", "found a number")


def test_schema_reports_every_problem(seeds):
    """A reader names the first problem and counts the rest; check lists them all."""
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "scan.json").read_text())
    doc.update(label_set=["x"], up="z", depth_scale=-1)
    (scan / "scan.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, "(and 2 more problems)")
    rc, out, _ = run_cli("check", scan)
    listed = [s for s in out.splitlines() if s.startswith(str(scan / "scan.json"))]
    assert rc == 1 and len(listed) == 3, out
    for field in ("'label_set'", "'depth_scale'", "'up'"):
        assert sum(field in s for s in listed) == 1, (field, listed)


# ------------------------------------------------------------------------- npz


def test_npz_with_garbage_member(seeds):
    scan = seeds.copy(seeds.fuse)
    path = scan / "semantics" / "000001.npz"
    path.unlink()
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("probs.npy", b"this is not an array")
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(path))
    assert not (scan / "fused.ply").exists()


def test_npz_with_empty_probs(seeds):
    scan = seeds.copy(seeds.fuse)
    path = scan / "semantics" / "000001.npz"
    np.savez(path, probs=np.zeros((0, 0, 37), np.float16))
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(path), "empty")


def test_fuser_rejects_empty_probs():
    from semloc.errors import ShapeError
    from semloc.fusion import Fuser

    fuser = Fuser(np.full((4, 3), 2.0), (5, 5, 2, 2), 4, 4, 37)
    with pytest.raises(ShapeError, match="h, w >= 1"):
        fuser.add_frame(np.eye(4), np.zeros((0, 0, 37), np.float32))


# -------------------------------------------------------------- absurd values


def test_tum_groundtruth_translation_1e308(seeds):
    src = seeds.copy(seeds.tum)
    gt = src / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    parts = lines[4].split()
    parts[1] = "1e308"
    lines[4] = " ".join(parts)
    gt.write_text("\n".join(lines) + "\n")
    rc, _, err = run_cli("import", "tum", src, seeds.work / "out-1e308")
    one_error(rc, err, str(gt), "line 5", "tx", "1e+06 m")
    assert not (seeds.work / "out-1e308").exists()


def test_fuse_poses_translation_1e308(seeds):
    scan = seeds.copy(seeds.fuse)
    lines = (scan / "poses.txt").read_text().splitlines()
    lines[1] = "0.0 0 0 1e308 0 0 0 1"
    (scan / "poses.txt").write_text("\n".join(lines) + "\n")
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(scan / "poses.txt"), "line 2", "tz")
    assert not (scan / "fused.ply").exists()


def test_poses_not_rigid(seeds):
    scan = seeds.copy(seeds.fuse)
    lines = (scan / "poses.txt").read_text().splitlines()
    lines[1] = "0.0 0 0 0 0 0 0 2"  # a quaternion of norm 2: a scaling, not a rotation
    (scan / "poses.txt").write_text("\n".join(lines) + "\n")
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(scan / "poses.txt"), "line 2", "quaternion norm")


def test_scannet_pose_not_rigid(seeds):
    src = seeds.copy(seeds.scannet)
    (src / "pose" / "1.txt").write_text("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n")
    rc, _, err = run_cli("import", "scannet", src, seeds.work / "out-rigid")
    one_error(rc, err, str(src / "pose" / "1.txt"), "not a rotation")


def test_scannet_intrinsics_1e308(seeds):
    src = seeds.copy(seeds.scannet)
    path = src / "intrinsic" / "intrinsic_color.txt"
    path.write_text("1e308 0 3.5 0\n0 4 2.5 0\n0 0 1 0\n0 0 0 1\n")
    rc, _, err = run_cli("import", "scannet", src, seeds.work / "out-k")
    one_error(rc, err, str(path), "'fx'")


def test_sidecar_mean_1e308(seeds):
    rc, err, sidecar = _sidecar_run(seeds, {"mean": 1e308})
    one_error(rc, err, str(sidecar), "'mean'")


def test_place_json_center_1e308(seeds):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "place.json").read_text())
    doc["objects"][0]["center"][2] = 1e308
    (scan / "place.json").write_text(json.dumps(doc))
    rc, _, err = run_cli("db", "add", seeds.work / "far.db", scan)
    one_error(rc, err, str(scan / "place.json"), "'objects[0].center[2]'")
    assert not (seeds.work / "far.db").exists()


def test_cloud_z_minus_3e38(seeds):
    """float32 holds -3e38; a room does not. check reports it, describe refuses it."""
    scan = seeds.copy(seeds.labelled)
    (scan / "place.json").unlink()
    from semloc.io.ply import read_ply

    cloud = read_ply(scan / "cloud.ply")
    cloud.points[5, 2] = -3e38
    write_ply(scan / "cloud.ply", cloud.points, cloud.colors, cloud.properties)
    rc, out, _ = run_cli("check", scan)
    assert rc == 1 and "beyond 1e+06 m" in out and "vertex 5" in out
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, str(scan / "cloud.ply"), "beyond 1e+06 m")
    assert not (scan / "place.json").exists()


# --------------------------------------------------------- warnings before errors


def _png_size(path: Path, width: int, height: int) -> None:
    raw = path.read_bytes()
    chunk = b"IHDR" + struct.pack(">II", width, height) + raw[24:29]
    path.write_bytes(
        raw[:8] + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk)) + raw[33:]
    )


def test_decompression_bomb_header_is_one_line(seeds):
    scan = seeds.copy(seeds.fuse)
    path = scan / "depth" / "000000.png"
    _png_size(path, 10_000, 10_000)  # 1e8 pixels: Pillow warns (bomb), then fails to decode
    rc, _, err = run_cli("fuse", scan)
    one_error(rc, err, str(path), "too large")


def test_float_overflow_in_ascii_ply_is_one_line(seeds):
    scan = seeds.copy(seeds.labelled_ascii)
    text = (scan / "cloud.ply").read_text().split("end_header\n")
    rows = text[1].splitlines()
    rows[0] = "1e308 " + rows[0].split(" ", 1)[1]  # float32 x: overflows to inf
    (scan / "cloud.ply").write_text(text[0] + "end_header\n" + "\n".join(rows) + "\n")
    rc, _, err = run_cli("describe", scan)
    one_error(rc, err, str(scan / "cloud.ply"), "NaN/inf")


def test_label_image_of_wrong_kind(seeds):
    scan = seeds.copy(seeds.segment)
    Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(scan / "labels" / "000001.png")
    rc, _, err = run_cli("segment", scan, "--model", "sim")
    one_error(rc, err, str(scan / "labels" / "000001.png"))


def test_tum_list_with_a_name_too_long_for_the_system(seeds):
    """Found by the fuzz suite: a file name of 400 characters made ``stat`` raise."""
    src = seeds.copy(seeds.tum)
    lines = (src / "rgb.txt").read_text().splitlines()
    lines[2] = "1.000000 rgb/" + "1" * 400 + ".png"
    (src / "rgb.txt").write_text("\n".join(lines) + "\n")
    rc, _, err = run_cli("import", "tum", src, seeds.work / "out-long")
    one_error(rc, err, "image listed in rgb.txt not found")


def test_rtabmap_poses_not_utf8(tmp_path):
    """The sixth text reader of the probe: RTAB-Map's poses.txt."""
    src = tmp_path / "export"
    for d in ("rgb", "depth", "calib"):
        (src / d).mkdir(parents=True)
    calib = (
        "%YAML:1.0\n---\nimage_width: 8\nimage_height: 6\ncamera_matrix:\n   rows: 3\n"
        "   cols: 3\n   data: [ 5., 0., 3.5, 0., 5., 2.5, 0., 0., 1. ]\n"
    )
    for n in (17, 154):
        Image.fromarray(np.full((6, 8, 3), n, np.uint8)).save(src / "rgb" / f"{n}.png")
        Image.fromarray(np.full((6, 8), 1000 + n, np.uint16)).save(src / "depth" / f"{n}.png")
        (src / "calib" / f"{n}.yaml").write_text(calib)
    line = "1.0 0.0 0.0 0.5 0.0 1.0 0.0 0.0 0.0 0.0 1.0 0.0"
    (src / "poses.txt").write_bytes(f"{line}\n{line} \xff\n".encode("latin-1"))
    rc, _, err = run_cli("import", "rtabmap", src, tmp_path / "out")
    one_error(rc, err, str(src / "poses.txt"), "line 2", "not UTF-8", "0xff")
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------- database rows

#: the damaged rows of the probe: (what, table, SQL value, the problem db check names)
DB_DAMAGE = {
    "blob where an integer belongs": ("stats", "places", "x'01'", "statistics row 'bosw'"),
    "real where a blob belongs": ("places", "bosw", "2.5", "bosw is a real, not a blob"),
    "text in a descriptor column": ("places", "boswp", "'abc'", "boswp is text, not a blob"),
    "text in an objects column": ("places", "objects", "'abc'", "objects is text"),
    "text in a cloud column": ("clouds", "cloud", "'abc'", "text where a blob belongs"),
    "scan name not UTF-8": ("places", "scan", "CAST(x'41ff' AS TEXT)", "scan name is not UTF-8"),
    "scan name a blob": ("places", "scan", "x'41ff'", "scan name is a blob"),
}


@pytest.fixture(scope="module")
def small_db(tmp_path_factory) -> tuple[Path, Path]:
    """(a database of 3 scans with clouds, the folder of its second scan)."""
    from fuzz_support import make_labelled_scan

    root = tmp_path_factory.mktemp("repro-db")
    scans = [make_labelled_scan(root / f"r{k}", place=True) for k in range(3)]
    db = root / "places.db"
    rc, _, err = run_cli("db", "add", db, *scans)
    assert rc == 0, err
    return db, scans[1]


@pytest.mark.parametrize("what", list(DB_DAMAGE))
def test_damaged_database_row(small_db, tmp_path, what):
    """db query: one line naming the database (and the row); db info: clean (exit 0 or
    one line); db check: exit 1 listing the damaged row."""
    import shutil
    import sqlite3

    seed, query_scan = small_db
    table, column, value, problem = DB_DAMAGE[what]
    db = tmp_path / "places.db"
    shutil.copyfile(seed, db)
    with sqlite3.connect(db) as con:
        where = " WHERE descriptor = 'bosw'" if table == "stats" else " WHERE rowid = 1"
        con.execute(f"UPDATE {table} SET {column} = {value}{where}")
        con.execute("DELETE FROM index_cache")
    rc, _, err = run_cli("db", "query", db, query_scan, "--json")
    line = one_error(rc, err, str(db), "semloc db check")
    if table == "places":
        assert "row 'r0'" in line or "row id 1" in line, line
    rc, out, err = run_cli("db", "info", db, "--json")
    assert "Traceback" not in err
    if rc == 0:
        assert not err and json.loads(out)["scans"] == 3
    else:
        one_error(rc, err, str(db))
    rc, out, err = run_cli("db", "check", db)
    assert rc == 1 and "Traceback" not in err, err
    listed = err.strip().splitlines()
    assert all(s.startswith(f"{db}: ") for s in listed), listed
    assert any(problem in s for s in listed), (problem, listed)


def test_duplicate_scan_message_names_the_option(small_db, tmp_path):
    """'(use --replace)' from the command and from the library alike."""
    import shutil

    from semloc.database import PlaceDatabase
    from semloc.errors import DatabaseError
    from semloc.pipeline import load_or_describe

    seed, scan = small_db
    db = tmp_path / "places.db"
    shutil.copyfile(seed, db)
    rc, _, err = run_cli("db", "add", db, scan)
    one_error(rc, err, str(db), "already in the database (use --replace)")
    with PlaceDatabase.open(db) as database:
        with pytest.raises(DatabaseError, match=r"already in the database \(use --replace\)"):
            database.add([load_or_describe(scan)])


@pytest.mark.parametrize(
    "props, needle",
    [
        ({"semloc": "[" * 5000 + "]" * 5000}, "nested more than 64 levels"),
        ({"semloc": '{"mean": ' + "9" * 6000 + "}"}, "not valid JSON"),
        ({"labels": "[" * 5000 + "]" * 5000}, "nested too deeply"),
    ],
)
def test_model_metadata_deeply_nested_or_huge(tmp_path, props, needle):
    """Found with the readers routed through semloc.io.text: JSON inside a model's
    metadata raised RecursionError (deep nesting) instead of one line."""
    pytest.importorskip("onnx", reason="building the test model needs onnx (dev extra)")
    import sys

    here = Path(__file__).resolve().parent.parent
    sys.path.insert(0, str(here))
    sys.path.insert(0, str(here / "segment"))
    from test_model_metadata import onnx_model

    from semloc.errors import FormatError
    from semloc.segment.metadata import read_onnx_metadata

    path = onnx_model(tmp_path / "m.onnx", props)
    with pytest.raises(FormatError, match=needle) as err:
        read_onnx_metadata(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize(
    "entry, needle",
    [
        ({"reference": "ref", "scans": True}, "'scans' must be a list"),
        (
            {"reference": "ref", "scans": [{"reference": "s", "transform": [10**400] * 16}]},
            "'transform' must hold 16 numbers",
        ),
    ],
)
def test_3rscan_index_of_wrong_types(tmp_path, entry, needle):
    """Found by the fuzz suite: 3RScan.json's 'scans' as a boolean (TypeError) and a
    transform of huge integers (OverflowError)."""
    from semloc.errors import FormatError
    from semloc.importers.rscan import read_meta

    path = tmp_path / "3RScan.json"
    path.write_text(json.dumps([entry]))
    with pytest.raises(FormatError, match=needle) as err:
        read_meta(path, "s")
    assert str(path) in str(err.value)
