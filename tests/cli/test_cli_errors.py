"""Exit statuses, one-line errors and whole-or-nothing outputs of the CLI."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from semloc.bench.synth import synthetic_places
from semloc.cli.app import main
from semloc.io.atomic import write_json
from semloc.io.place import write_place
from semloc.io.ply import write_ply
from semloc.io.scan import ScanInfo, write_scan_info
from semloc.matching.config import DEFAULT, MatchConfig


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _labelled_scan(folder, labels):
    write_scan_info(ScanInfo(path=folder, name=folder.name))
    pts = np.random.default_rng(0).random((len(labels), 3))
    write_ply(folder / "cloud.ply", pts, None, {"label": labels})


def test_check_exits_1_on_problems_and_0_when_valid(tmp_path, capsys):
    good, bad = tmp_path / "good", tmp_path / "bad"
    _labelled_scan(good, np.full(100, 5, np.uint8))
    _labelled_scan(bad, np.full(100, 99, np.uint8))  # outside sunrgbd37's 0..37
    code, out, _ = _run(capsys, "check", good)
    assert code == 0 and out == ""
    code, out, _ = _run(capsys, "check", bad)
    assert code == 1 and "labels must lie in 0..37" in out
    code, _, _ = _run(capsys, "check", tmp_path / "missing")
    assert code == 1


@pytest.mark.parametrize(
    "field,value,message",
    [
        ("graph", [], "'graph' must be an object"),
        ("params", "x", "'params' must be an object"),
        ("bosw", [-1] + [0] * 33, "non-negative whole number"),
        ("bosw", [1.7] + [0] * 33, "non-negative whole number"),
    ],
)
def test_malformed_place_json_is_one_line(tmp_path, place_scans, capsys, field, value, message):
    folder = place_scans[0]
    doc = json.loads((folder / "place.json").read_text())
    doc[field] = value
    (folder / "place.json").write_text(json.dumps(doc))
    code, _, err = _run(capsys, "db", "add", tmp_path / "x.db", folder)
    assert code == 1
    assert err.count("\n") == 1 and str(folder / "place.json") in err and message in err
    assert not (tmp_path / "x.db").exists()  # nothing was created


def test_duplicate_scan_names_fail_before_the_database_is_created(tmp_path, place_scans, capsys):
    code, _, err = _run(capsys, "db", "add", tmp_path / "d.db", place_scans[0], place_scans[0])
    assert code == 1 and "also used by" in err and str(place_scans[0]) in err
    assert not (tmp_path / "d.db").exists()


def test_evaluate_without_clouds_writes_every_output(tmp_path, place_scans, capsys):
    out = tmp_path / "ev"
    code, stdout, err = _run(capsys, "evaluate", tmp_path / "ds", "--out", out, "--json")
    assert code == 0, err
    assert json.loads(stdout)["queries"] == 6
    assert {p.name for p in out.iterdir()} == {"evaluation.json", "pr_curve.png", "report.html"}


def test_atomic_writes_get_the_usual_file_mode(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "a.json", {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE((tmp_path / "a.json").stat().st_mode) == 0o644


def test_config_file_round_trip_and_use(tmp_path, place_scans, capsys):
    cfg_path = tmp_path / "cfg.json"
    # stricter than any of these places can meet
    cfg = DEFAULT.updated({"accept": {"min_fraction": 0.99}})
    write_json(cfg_path, cfg.to_json())
    assert MatchConfig.from_json(json.loads(cfg_path.read_text())) == cfg
    db = tmp_path / "p.db"
    assert _run(capsys, "db", "add", db, *place_scans[1:])[0] == 0
    code, out, err = _run(capsys, "db", "query", db, place_scans[0], "--json", "--config", cfg_path)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["config"]["accept"]["min_fraction"] == 0.99 and doc["accepted"] is False
    assert doc["config"] == cfg.to_json()
    # a partial document sets one field deep in the tree, over --preset's tree
    part = tmp_path / "part.json"
    part.write_text(json.dumps({"verify": {"ransac": {"tol": 0.2}}}))
    code, out, err = _run(capsys, "db", "query", db, place_scans[0], "--json", "--config", part)
    assert code == 0, err
    echoed = json.loads(out)["config"]
    assert echoed == DEFAULT.updated({"verify": {"ransac": {"tol": 0.2}}}).to_json()
    for doc, key in (
        ({**cfg.to_json(), "colour": "red"}, "'colour'"),
        ({"align": {"icp": {"radiuss": [0.1]}}}, "'align.icp.radiuss'"),
        ({"accept": {"min_covisible": "high"}}, "accept.min_covisible"),
        ({"verify": {"top": -1}}, "verify.top must be >= 0"),
    ):
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(doc))
        code, out, err = _run(capsys, "db", "query", db, place_scans[0], "--config", bad)
        assert code == 1 and out == "" and key in err and str(bad) in err, err
        assert err.count("\n") == 1 and "Traceback" not in err


def test_calibrate_needs_a_revisited_place(tmp_path, capsys):
    for place in synthetic_places(3, seed=1):
        folder = tmp_path / "once" / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place=place.scan))
        write_place(folder / "place.json", place)
    code, _, err = _run(capsys, "calibrate", tmp_path / "once")
    assert code == 1 and "scanned more than once" in err
    assert err.count("\n") == 1
    # every scan of one place: no new place and no other place to learn from
    for place in synthetic_places(3, seed=1):
        folder = tmp_path / "same" / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place="same"))
        write_place(folder / "place.json", place)
    code, _, err = _run(capsys, "calibrate", tmp_path / "same")
    assert code == 1 and "2 places or more" in err and "Traceback" not in err
    assert err.count("\n") == 1
