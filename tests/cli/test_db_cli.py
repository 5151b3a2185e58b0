"""``semloc db add|query|info`` through the real app (semloc.cli.app.main / app)."""

from __future__ import annotations

import json
import sqlite3

import pytest
from typer.testing import CliRunner

from semloc.bench.synth import synthetic_places
from semloc.cli.app import app, main
from semloc.io.place import write_place
from semloc.io.scan import ScanInfo, write_scan_info

BASE_KEYS = {"query", "match", "accepted", "ratio", "candidates", "pose"}
CANDIDATE_KEYS = {"scan", "place", "z_sw", "z_swp", "L_sw", "L_swp", "L"}


@pytest.fixture
def scans(tmp_path):
    """Eight scan folders (four rooms, two scans each) holding scan.json and place.json."""
    folders = []
    for place in synthetic_places(8, seed=3):
        folder = tmp_path / "scans" / place.scan
        write_scan_info(ScanInfo(path=folder, name=place.scan, place=place.place,
                                 condition=place.condition))  # fmt: skip
        write_place(folder / "place.json", place)  # after scan.json: newer, so it is read
        folders.append(folder)
    return folders


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_add_query_info(tmp_path, scans, capsys):
    db = tmp_path / "places.db"
    # every scan of rooms 0-2 and the first of room 3; room 3's second scan is the query
    code, out, _ = _run(capsys, "db", "add", db, *scans[:7], "--json")
    assert code == 0
    assert json.loads(out) == {"db": str(db), "added": 7, "clouds": 0, "scans": 7}

    code, out, _ = _run(capsys, "db", "query", db, scans[7], "--json")
    assert code == 0
    doc = json.loads(out)
    assert BASE_KEYS <= doc.keys()
    assert doc["query"] == scans[7].name
    if doc["accepted"]:  # verified: the 4x4 pose of the query in the matched scan
        assert len(doc["pose"]) == 4 and doc["pose"][3] == [0.0, 0.0, 0.0, 1.0]
    else:
        assert doc["pose"] is None
    assert 1 <= len(doc["candidates"]) <= 5
    assert all(CANDIDATE_KEYS <= c.keys() for c in doc["candidates"])
    assert doc["candidates"][0]["place"] == "synth3-r000003"  # the room's other scan
    assert doc["match"] in (None, "synth3-r000003")
    assert doc["preset"] == "default"

    code, out, _ = _run(capsys, "db", "query", db, scans[7], "--json", "--top-k", "2",
                        "--preset", "paper")  # fmt: skip
    doc = json.loads(out)
    assert code == 0 and len(doc["candidates"]) == 2 and doc["preset"] == "paper"

    code, out, _ = _run(capsys, "db", "query", db, scans[7], "--json", "--preset", "graph")
    doc = json.loads(out)
    assert code == 0 and doc["preset"] == "graph"
    best = doc["candidates"][0]
    assert best["place"] == "synth3-r000003" and 0 < best["graph"]["similarity"] <= 1
    assert best["graph"]["pairs"] >= 2

    code, out, _ = _run(capsys, "db", "query", db, scans[7])  # human: table + verdict
    assert code == 0
    assert scans[6].name in out and ("match:" in out or "new place:" in out)

    code, out, _ = _run(capsys, "db", "info", db, "--json")
    info = json.loads(out)
    assert code == 0
    assert info["scans"] == 7 and info["format"] == "semloc-db/2"
    assert info["names"] == [s.name for s in scans[:7]]
    assert info["bytes"] == db.stat().st_size and info["places"] == 4
    code, out, _ = _run(capsys, "db", "info", db)
    assert code == 0 and "scans: 7 of 4 places" in out


def test_add_existing_scan_needs_replace(tmp_path, scans, capsys):
    db = tmp_path / "places.db"
    assert _run(capsys, "db", "add", db, scans[0])[0] == 0
    code, out, err = _run(capsys, "db", "add", db, scans[1], scans[0])
    assert code == 1 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(db) in lines[0] and "already in the database" in lines[0]
    code, out, _ = _run(capsys, "db", "add", db, scans[1], scans[0], "--replace", "--json")
    assert code == 0 and json.loads(out)["scans"] == 2


@pytest.mark.parametrize("content", [b"not a database at all" * 100, b""])
def test_bad_database_file_is_one_line_and_exit_1(tmp_path, scans, capsys, content):
    bad = tmp_path / "bad.db"
    bad.write_bytes(content)
    code, out, err = _run(capsys, "db", "query", bad, scans[0], "--json")
    assert code == 1 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1
    assert str(bad) in lines[0] and "database" in lines[0]
    assert "Traceback" not in err


def test_other_sqlite_file_and_missing_database(tmp_path, scans, capsys):
    other = tmp_path / "other.db"
    conn = sqlite3.connect(other)
    conn.execute("CREATE TABLE t (x)")
    conn.commit()
    conn.close()
    for args in (("db", "add", other, scans[0]), ("db", "info", tmp_path / "missing.db")):
        code, out, err = _run(capsys, *args)
        assert code == 1 and out == ""
        assert len(err.strip().splitlines()) == 1
    assert "no meta table" in _run(capsys, "db", "info", other)[2]
    assert not (tmp_path / "missing.db").exists()


def test_bad_option_values_are_one_line_and_bad_usage_exits_2(tmp_path, scans, capsys):
    db, scan = str(tmp_path / "x.db"), str(scans[0])
    for extra, name in ((["--preset", "fancy"], "--preset"), (["--top-k", "0"], "--top-k")):
        assert main(["db", "query", db, scan, *extra]) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("semloc: error: ") and name in err[0]
    # an unknown option or a missing argument: click's usage message, exit 2
    assert main(["db", "query", db, scan, "--fancy"]) == 2
    assert main(["db", "query", db]) == 2
    assert "Usage:" in capsys.readouterr().err


def test_help_lists_defaults():
    result = CliRunner().invoke(app, ["db", "query", "--help"])
    assert result.exit_code == 0
    assert "default: 5" in result.output and "--preset" in result.output


def test_help_keeps_extras_in_brackets():
    """Help texts are plain text: `pip install 'semloc[dask]'` keeps its brackets."""
    for argv, extra in ((["evaluate", "--help"], "semloc[dask]"),
                        (["evaluate", "--help"], "semloc[appearance]"),
                        (["batch", "--help"], "semloc[dask]"),
                        (["loop", "--help"], "semloc[loop]")):  # fmt: skip
        result = CliRunner().invoke(app, argv, terminal_width=200)
        assert result.exit_code == 0
        assert extra in result.output, (argv, extra)
        assert "\\[" not in result.output
