"""``semloc sim``: writes checkable scan folders, one JSON document, clear errors."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from semloc.cli.app import app, main
from semloc.errors import InputError
from semloc.io.scan import check_scan, find_scans, read_scan_info

runner = CliRunner()


def test_sim_json_and_folders(tmp_path):
    out = tmp_path / "ds"
    args = [
        "sim",
        str(out),
        "--rooms",
        "3",
        "--scans",
        "2",
        "--density",
        "150",
        "--twins",
        "1",
        "--once",
        "0.34",
        "--json",
    ]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["out"] == str(out)
    assert doc["rooms"] == 3
    scans = find_scans(out)
    assert doc["scans"] == len(scans) == sum(len(v) for v in doc["places"].values())
    assert len(doc["twins"]) == 1 and len(doc["twins"][0]) == 2
    assert doc["twins"][0][0] in doc["places"] and doc["twins"][0][1] in doc["places"]
    assert len(doc["new_places"]) == 1 and len(doc["places"][doc["new_places"][0]]) == 1
    for path in scans:
        assert check_scan(path) == []
        info = read_scan_info(path)
        assert path.name in doc["places"][info.place]
    # same seed, same bytes
    res2 = runner.invoke(app, [*args[:1], str(tmp_path / "ds2"), *args[2:]])
    assert res2.exit_code == 0
    for path in scans:
        again = tmp_path / "ds2" / path.name
        assert (again / "cloud.ply").read_bytes() == (path / "cloud.ply").read_bytes()
        assert (again / "scan.json").read_bytes() == (path / "scan.json").read_bytes()


def test_sim_human_summary(tmp_path):
    res = runner.invoke(
        app,
        ["sim", str(tmp_path), "--rooms", "1", "--scans", "1", "--density", "100", "--seed", "4"],
    )
    assert res.exit_code == 0
    assert "wrote 1 scans of 1 rooms" in res.stderr
    assert res.stdout == ""


def test_help_shows_defaults():
    res = runner.invoke(app, ["sim", "--help"], terminal_width=200)
    assert res.exit_code == 0
    for flag, default in (
        ("--rooms", "12"),
        ("--scans", "3"),
        ("--seed", "0"),
        ("--twins", "0.2"),
        ("--once", "0.15"),
        ("--density", "1000.0"),
    ):
        assert flag in res.stdout
        assert f"default: {default}" in res.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--rooms", "0"], "--rooms must be at least 1, found 0"),
        (["--scans", "0"], "--scans must be at least 1, found 0"),
        (["--twins", "1.5"], "--twins must be a fraction in [0, 1], found 1.5"),
        (["--once", "-0.2"], "--once must be a fraction in [0, 1], found -0.2"),
        (["--density", "0"], "--density must be a number >= 10"),
        (["--density", "1e-9"], "--density must be a number >= 10"),
    ],
)
def test_bad_values_exit_1_with_one_line(tmp_path, capsys, args, message):
    res = runner.invoke(app, ["sim", str(tmp_path / "x"), *args])
    assert res.exit_code == 1
    assert isinstance(res.exception, InputError)
    assert main(["sim", str(tmp_path / "x"), *args]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (tmp_path / "x").exists()


def test_existing_other_scans_exit_1(tmp_path, capsys):
    assert main(["sim", str(tmp_path), "--rooms", "2", "--scans", "1", "--density", "100"]) == 0
    capsys.readouterr()
    assert main(["sim", str(tmp_path), "--rooms", "1", "--scans", "1", "--density", "100"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "already holds scan folders" in err
