"""End to end on a small stitched sequence: semloc loop --json, the files it writes,
submap export, and semloc relocalise against a database of the exported submaps."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semloc.cli.app import main

pytest.importorskip("gtsam", reason="semloc loop needs semloc[loop] (gtsam)")
pytest.importorskip("evo", reason="semloc loop needs semloc[loop] (evo)")

pytestmark = pytest.mark.slow

KEYS = {"loops", "ate_before", "ate_after", "rpe_before", "rpe_after", "frames", "submaps",
        "evaluation", "timing", "files", "submap_list", "config"}  # fmt: skip
LOOP_KEYS = {"from", "to", "frames", "pose", "inliers", "score", "information", "rejected"}


@pytest.fixture(scope="module")
def sequence(tmp_path_factory):
    from semloc.loop.synthetic import StitchConfig, write_stitched_sequence

    out = tmp_path_factory.mktemp("loop") / "seq"
    cfg = StitchConfig(rooms=2, visits=((0, 0), (1, 0), (0, 1)), frames=16, gap=12.0)
    return write_stitched_sequence(out, cfg)


def test_loop_json_and_files(sequence, tmp_path, capsys):
    from semloc.loop.posegraph import read_g2o

    out = tmp_path / "out"
    code = main(["loop", str(sequence), "--out", str(out), "--json", "--export-submaps"])
    stdout, _ = capsys.readouterr()
    assert code == 0
    doc = json.loads(stdout)
    assert KEYS <= set(doc)
    assert {"precision", "recall", "revisits"} <= set(doc["evaluation"])
    assert doc["frames"] == 48 and doc["submaps"] == len(doc["submap_list"]) >= 3
    for d in doc["loops"]:
        assert LOOP_KEYS <= set(d)
        assert np.asarray(d["pose"]).shape == (4, 4)
        assert np.asarray(d["information"]).shape == (6, 6)
    assert doc["ate_before"] > 0 and doc["ate_after"] > 0
    for name in ("trajectory.txt", "odometry.txt", "graph.g2o", "loops.json", "report.html"):
        assert (out / name).is_file()
    assert json.loads((out / "loops.json").read_text())["loops"] == doc["loops"]
    graph = read_g2o(out / "graph.g2o")
    assert len(graph.nodes) == 48 and len(graph.loops) == len(doc["loops"])
    traj = (out / "trajectory.txt").read_text().splitlines()
    assert sum(not line.startswith("#") for line in traj) == 48
    html = (out / "report.html").read_text()
    assert "<img" in html and "Loops" in html
    # the revisit of room 0 is found and straightens the trajectory
    assert doc["evaluation"]["revisits_found"] == 1
    assert doc["evaluation"]["precision"] == 1.0
    assert doc["ate_after"] < doc["ate_before"]
    sub = sorted((out / "submaps").iterdir())
    assert len(sub) == doc["submaps"]
    scan = json.loads((sub[0] / "scan.json").read_text())
    assert np.asarray(scan["map_pose"]).shape == (4, 4)


def test_relocalise_against_exported_submaps(sequence, tmp_path, capsys):
    out = tmp_path / "map"
    assert main(["loop", str(sequence), "--out", str(out), "--export-submaps"]) == 0
    capsys.readouterr()
    db = tmp_path / "building.db"
    first_room = [p for p in sorted((out / "submaps").iterdir())][:2]
    assert main(["db", "add", str(db), *map(str, first_room)]) == 0
    capsys.readouterr()
    code = main(["relocalise", str(db), str(first_room[0]), "--json"])
    stdout, _ = capsys.readouterr()
    assert code == 0
    doc = json.loads(stdout)
    assert {"query", "match", "accepted", "candidates", "pose", "map_pose"} <= set(doc)
    # a stored submap queried against the database finds itself, at its own map pose
    assert doc["accepted"] and doc["match"] == first_room[0].name
    own = json.loads((first_room[0] / "scan.json").read_text())["map_pose"]
    np.testing.assert_allclose(doc["map_pose"], own, atol=0.05)
