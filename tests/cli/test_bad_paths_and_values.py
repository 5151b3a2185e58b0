"""Outputs that cannot be written, and values that pass a type check but not the work
they feed (a tiny cell, an underflowing direction, a huge map): one line, exit 1, before
the work and with nothing half-written."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from semloc.bench.synth import synthetic_places
from semloc.cli.app import main
from semloc.database import PlaceDatabase
from semloc.errors import DatabaseError, ExtentError, InputError
from semloc.geometry.voxels import voxel_keys
from semloc.io.atomic import atomic_open, check_writable, write_json
from semloc.io.place import write_place
from semloc.io.scan import ScanInfo, write_scan_info


def _one_line(capsys, *args, names=()):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    assert code == 1, (args, out, err)
    assert "Traceback" not in err and err.count("\n") == 1, err
    for name in names:
        assert str(name) in err, (name, err)
    return err


def test_atomic_open_names_a_path_it_cannot_write(tmp_path):
    (tmp_path / "dir").mkdir()
    with pytest.raises(InputError, match="is a folder") as err:
        write_json(tmp_path / "dir", {})
    assert str(tmp_path / "dir") in str(err.value)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="cannot be written"):
        write_json(tmp_path / "file" / "a.json", {})  # a file where a folder goes
    with pytest.raises(InputError, match="cannot be written"), atomic_open("/proc/semloc.json"):
        pass
    # the rename fails (the target became a folder while written): no temporary left
    with pytest.raises(InputError, match="cannot be written"):
        with atomic_open(tmp_path / "late.json") as fh:
            fh.write("{}")
            (tmp_path / "late.json").mkdir()
    assert not list(tmp_path.glob(".*.tmp"))


def test_check_writable_creates_nothing(tmp_path):
    check_writable(tmp_path / "a" / "b" / "c.json")
    check_writable(tmp_path / "new" / "folder", folder=True)
    assert not (tmp_path / "a").exists() and not (tmp_path / "new").exists()
    (tmp_path / "f").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_writable(tmp_path / "f", folder=True)
    with pytest.raises(InputError, match="is a folder"):
        check_writable(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        check_writable(tmp_path / "f" / "x" / "y.json")
    with pytest.raises(InputError, match="cannot be written"):  # root may, /proc may not
        check_writable("/proc/semloc/c.json")
    (tmp_path / "link").symlink_to(tmp_path / "nowhere")
    with pytest.raises(InputError, match="link to nothing"):
        check_writable(tmp_path / "link", folder=True)


def test_evaluate_and_calibrate_check_out_before_the_queries(
    tmp_path, place_scans, capsys, monkeypatch
):
    import semloc.cli.evaluate as cli_evaluate
    import semloc.evaluate.calibration as calibration

    def work(*args, **kwargs):
        raise AssertionError("the work ran before the output was checked")

    monkeypatch.setattr(cli_evaluate, "leave_one_out", work)
    monkeypatch.setattr(calibration, "calibrate_places", work)
    (tmp_path / "f").write_text("x")
    _one_line(capsys, "evaluate", tmp_path / "ds", "--workers", "1", "--out", tmp_path / "f",
              names=[tmp_path / "f"])  # fmt: skip
    _one_line(capsys, "calibrate", tmp_path / "ds", "--out", tmp_path, names=[tmp_path])
    _one_line(capsys, "calibrate", tmp_path / "ds", "--out", "/proc/semloc/c.json",
              names=["/proc"])  # fmt: skip


def test_sim_demo_and_import_outputs(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    _one_line(capsys, "sim", tmp_path / "f" / "o", "--rooms", "2", "--scans", "1",
              names=["not a folder"])  # fmt: skip
    _one_line(capsys, "sim", "/proc/semloc-sim", "--rooms", "2", "--scans", "1",
              names=["/proc"])  # fmt: skip
    _one_line(capsys, "demo", "--out", tmp_path / "f", "--rooms", "1", "--no-render",
              names=["not a folder"])  # fmt: skip
    _one_line(capsys, "demo", "--loop", "--out", tmp_path / "f", names=["not a folder"])
    # an unknown baseline is refused before the dataset is simulated
    _one_line(capsys, "demo", "--out", tmp_path / "d", "--baselines", "zz", names=["zz"])
    assert not (tmp_path / "d").exists()


def test_fuse_writes_no_output_when_one_cannot_be_written(tmp_path, capsys):
    from tests.cli.test_option_errors import scan as make_scan

    folder = make_scan.__wrapped__(tmp_path)
    (folder / "fused.ply").mkdir()
    _one_line(capsys, "fuse", folder, names=["fused.ply"])
    assert not (folder / "fused_probs.npy").exists()  # not one output new and one missing


@pytest.mark.parametrize(
    ("args", "name"),
    [
        (["--depth-scale", "-1"], "--depth-scale"),
        (["--depth-scale", "nan"], "--depth-scale"),
        (["--depth-scale", "0"], "--depth-scale"),
        (["--depth-scale", "1e12"], "--depth-scale"),
        (["--voxel", "nan"], "--voxel"),
    ],
)
def test_import_refuses_values_scan_json_cannot_hold(tmp_path, capsys, args, name):
    (tmp_path / "src").mkdir()
    _one_line(capsys, "import", "tum", tmp_path / "src", tmp_path / "out", *args, names=[name])
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "args",
    [
        ["bench", "query", "--sizes", "3", "--queries", "1", "--seed", "-1"],
        ["sim", "x", "--seed", "-1"],
        ["segment", "x", "--model", "sim", "--output-size", "100000x100000"],
        ["sim", "t", "--trajectory", "--rooms", "2", "--revisits", "1", "--twin-pairs", "0",
         "--speed", "1", "--fps", "1e-6"],
    ],
)  # fmt: skip
def test_values_that_would_crash_the_work(tmp_path, capsys, args, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _one_line(capsys, *args)
    assert any(k in err for k in ("--seed", "--output-size", "fps"))
    assert not (tmp_path / "x").exists() and not (tmp_path / "t").exists()


def test_config_cells_too_fine_for_memory(tmp_path, place_scans, capsys):
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), *map(str, place_scans[:4]), "--json"]) == 0
    capsys.readouterr()
    for doc, name in [({"align": {"register": {"cell": 1e-6}}}, "register.cell"),
                      ({"accept": {"shared_voxel": 1e-7}}, "shared_voxel"),
                      ({"accept": {"walls": {"cell": 1e-7}}}, "walls.cell")]:  # fmt: skip
        (tmp_path / "c.json").write_text(json.dumps(doc))
        _one_line(capsys, "db", "query", db, place_scans[4], "--config", tmp_path / "c.json",
                  names=[name])  # fmt: skip


def test_voxel_keys_beyond_the_grid_is_a_known_error():
    with pytest.raises(ExtentError, match="too large for the voxel size"):
        voxel_keys(np.array([[0.0, 0.0, 0.0], [1e12, 0.0, 0.0]]), 0.2)
    assert issubclass(ExtentError, ValueError)  # callers of the core catch ValueError


def test_an_underflowing_up_is_refused(tmp_path, place_scans, capsys):
    folder = place_scans[0]
    doc = json.loads((folder / "scan.json").read_text())
    doc["up"] = [1e-300, 0, 0]  # not all zero, but it normalises to NaN
    (folder / "scan.json").write_text(json.dumps(doc))
    code = main(["check", str(folder)])
    out, err = capsys.readouterr()
    assert code == 1 and "direction" in out + err


def test_db_check_on_a_damaged_file_is_one_problem(tmp_path, place_scans, capsys):
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), *map(str, place_scans)]) == 0
    capsys.readouterr()
    data = bytearray(db.read_bytes())
    assert len(data) > 8392
    data[8192:8392] = bytes(b ^ 0x55 for b in data[8192:8392])
    db.write_bytes(bytes(data))
    code = main(["db", "check", str(db)])
    out, err = capsys.readouterr()
    assert code == 1 and "Traceback" not in err
    assert "malformed" in out + err or "cannot read" in out + err


def test_map_poses_must_be_rigid(tmp_path, capsys):
    def scan_with(name, pose):
        place = next(iter(synthetic_places(2, seed=3)))
        folder = tmp_path / name / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place=place.place,
                                 extra={"map_pose": pose.tolist()}))  # fmt: skip
        write_place(folder / "place.json", place)
        return folder

    far = np.eye(4)
    far[0, 3] = 1e300
    for k, T in enumerate((np.diag([1.0, 1.0, -1.0, 1.0]), far)):  # a reflection; far away
        folder = scan_with(f"bad{k}", T)
        _one_line(capsys, "db", "add", tmp_path / "m.db", folder, names=["map_pose"])
    if (tmp_path / "m.db").exists():  # no row lost, none half-added
        with PlaceDatabase.open(tmp_path / "m.db") as bad_db:
            assert bad_db.scans() == []
    # a stored pose damaged afterwards: read as an error, and db check names it
    folder = scan_with("good", np.eye(4))
    db = tmp_path / "ok.db"
    assert main(["db", "add", str(db), str(folder)]) == 0
    capsys.readouterr()
    with sqlite3.connect(db) as conn:
        conn.execute("UPDATE map_poses SET pose = ?", (np.full(16, np.nan).tobytes(),))
    assert main(["db", "check", str(db)]) == 1
    out, err = capsys.readouterr()
    assert "map pose of" in out + err
    with PlaceDatabase.open(db) as opened, pytest.raises(DatabaseError, match="map pose of"):
        opened.map_pose(folder.name)


def test_clustering_far_flung_points_is_a_known_error():
    from semloc.objects import _voxel_components

    pts = np.array([[0.0, 0.0, 0.0], [1e15, 1e15, 1e15], [0.01, 0.0, 0.0]])
    with pytest.raises(ExtentError, match="cluster distance"):
        _voxel_components(pts, 0.05)  # the flat voxel keys would overflow int64
    np.testing.assert_array_equal(_voxel_components(pts[[0, 2]], 0.05), [0, 0])


def test_two_folders_with_one_scan_name_are_refused(tmp_path, place_scans, capsys):
    import shutil

    shutil.copytree(place_scans[0], tmp_path / "ds" / "zz-copy")  # the same scan.json name
    for cmd in (["evaluate", "--workers", "1"], ["compare"], ["calibrate"]):
        _one_line(capsys, cmd[0], tmp_path / "ds", *cmd[1:], names=["zz-copy", place_scans[0].name])


def test_bench_sizes_must_not_be_empty(capsys):
    _one_line(capsys, "bench", "query", "--sizes", "", names=["--sizes"])


def test_scan_json_names_the_row_not_a_stale_place_json(tmp_path, place_scans, capsys):
    doc = json.loads((place_scans[0] / "scan.json").read_text())
    old = doc["name"]
    doc["name"] = "renamed"
    (place_scans[0] / "scan.json").write_text(json.dumps(doc))
    (place_scans[0] / "place.json").touch()  # still newer than scan.json: not described again
    db = tmp_path / "n.db"
    assert main(["db", "add", str(db), str(place_scans[0])]) == 0
    capsys.readouterr()
    with PlaceDatabase.open(db) as opened:
        assert opened.scans() == ["renamed"] and old != "renamed"


@pytest.mark.parametrize(
    ("option", "value"),
    [("--verify-tol", "0"), ("--verify-tol", "nan"), ("--max-false-accept", "2"),
     ("--verify-top", "-1")],
)  # fmt: skip
def test_calibrate_options_are_named(tmp_path, place_scans, capsys, option, value):
    _one_line(capsys, "calibrate", tmp_path / "ds", option, value, names=[option])


def test_json_documents_are_standard_json(tmp_path, capsys):
    from semloc.cli.common import print_json

    doc = {"rmse": float("nan"), "a": [1.0, float("inf"), np.float32("nan")], "n": np.arange(2.0)}
    print_json(doc)
    text = capsys.readouterr().out
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"rmse": None, "a": [1.0, None, None], "n": [0.0, 1.0]}
    write_json(tmp_path / "d.json", doc)
    assert json.loads((tmp_path / "d.json").read_text())["rmse"] is None


@pytest.mark.parametrize("value", ["inf", "nan", "0", "-1"])
def test_describe_distance_is_checked(tmp_path, capsys, value):
    folder = tmp_path / "s"
    pts = np.random.default_rng(0).random((200, 3))
    write_scan_info(ScanInfo(path=folder, name="s"))
    from semloc.io.ply import write_ply

    write_ply(folder / "cloud.ply", pts, None, {"label": np.full(200, 5, np.uint8)})
    _one_line(capsys, "describe", folder, "--distance", value, names=["--distance"])
    assert not (folder / "place.json").exists()


def test_grids_and_neighbour_tables_too_large_for_memory():
    from semloc.matching.register import RegisterConfig
    from semloc.regularise.crf import CrfConfig, check_config

    with pytest.raises(InputError, match="yaw_step"):
        RegisterConfig(yaw_step=1e-9)  # 360e9 turned maps
    with pytest.raises(InputError, match="crf k"):
        check_config(CrfConfig(k=100000))  # an N x 100000 neighbour table
    check_config(CrfConfig(k=256))
    RegisterConfig(yaw_step=0.5)


def test_a_query_whose_alignment_finds_no_pairs_prints_and_is_valid_json(tmp_path, capsys):
    from semloc.io.ply import write_ply

    rng = np.random.default_rng(0)
    for name, label in (("a", 5), ("b", 7)):
        folder = tmp_path / name
        write_scan_info(ScanInfo(path=folder, name=name, place=name, extra={"up": [0, 0, 1]}))
        write_ply(folder / "cloud.ply", rng.random((400, 3)) * 3, None,
                  {"label": np.full(400, label, np.uint8)})  # fmt: skip
    db = tmp_path / "q.db"
    assert main(["db", "add", str(db), str(tmp_path / "a")]) == 0
    capsys.readouterr()
    texts = []
    for extra in ([], ["--json"]):
        code = main(["db", "query", str(db), str(tmp_path / "b"), *extra])
        out, err = capsys.readouterr()
        assert code == 0 and "Traceback" not in err, err
        texts.append(out)
    # no label in common: the ICP pairs nothing, its rmse is NaN
    assert json.loads(texts[1])["refinement"]["rmse"] is None  # null, valid JSON
    assert "rmse n/a" in " ".join(texts[0].split())


def test_a_database_under_a_file_says_so(tmp_path, place_scans, capsys):
    (tmp_path / "afile").write_text("x")
    err = _one_line(capsys, "db", "add", tmp_path / "afile" / "x.db", place_scans[0])
    assert "is a file, not a folder" in err and "does not exist" not in err
