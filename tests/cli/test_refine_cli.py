"""The verified pose refined by ICP: `db query` on scan folders, `evaluate`'s pose errors."""

from __future__ import annotations

import json
import sqlite3

import numpy as np
import pytest

from semloc.cli.app import main
from semloc.geometry import pose_error
from semloc.io.scan import find_scans
from semloc.sim import SimConfig
from semloc.sim.dataset import generate_dataset


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """Three rooms scanned twice (no twins, none scanned once)."""
    out = tmp_path_factory.mktemp("refine") / "data"
    cfg = SimConfig(rooms=3, scans=2, seed=11, twins=0.0, once=0.0, kinds=("office", "bedroom"))
    generate_dataset(out, cfg)
    return find_scans(out)


def _truth(scan_dir):
    return np.asarray(json.loads((scan_dir / "scan.json").read_text())["sim"]["pose"])


def _strict(token):
    raise AssertionError(f"not JSON: {token}")


def _query(capsys, db, scan):
    assert main(["db", "query", str(db), str(scan), "--json"]) == 0
    return json.loads(capsys.readouterr().out, parse_constant=_strict)  # no NaN


def test_query_refines_the_pose_on_the_added_folder(tmp_path, dataset, capsys):
    firsts = [s for s in dataset if s.name.endswith("-a")]
    seconds = [s for s in dataset if s.name.endswith("-b")]
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), *map(str, firsts)]) == 0
    capsys.readouterr()
    accepted = 0
    for q in seconds:
        doc = _query(capsys, db, q)
        if not doc["accepted"]:  # a revisit may fall short of the check
            continue
        accepted += 1
        assert doc["match_scan"] == q.name[:-2] + "-a"
        assert doc["refinement"]["method"] == "dense"
        assert doc["refinement"]["overlap"] > 0.3
        assert doc["refinement"]["covisible_overlap"] >= 0.28  # the default's threshold
        aligned = [c["aligned"] for c in doc["candidates"] if "aligned" in c]
        assert aligned and max(a["object_overlap"] for a in aligned) > 0.3
        truth = _truth(dataset[dataset.index(q) - 1]) @ np.linalg.inv(_truth(q))
        rot, tr = pose_error(np.asarray(doc["pose"]), truth)
        assert rot < 1.0 and tr < 0.03, (q.name, rot, tr)
    assert accepted >= 2


def test_query_without_sources_keeps_the_ransac_pose(tmp_path, dataset, capsys):
    """A database without recorded folders (older, or the folders are gone) still
    answers, with the pose from the object centres and no refinement."""
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), str(dataset[2])]) == 0
    with sqlite3.connect(db) as conn:
        conn.execute("DROP TABLE sources")
    capsys.readouterr()
    doc = _query(capsys, db, dataset[3])
    assert doc["accepted"] and doc["refinement"] is None and doc["pose"] is not None


def test_evaluate_reports_pose_errors(dataset, capsys):
    root = dataset[0].parent
    assert main(["evaluate", str(root), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    pose = doc["descriptors"]["default"]["pose"]
    assert pose["matches"] == pose["refined"] >= 3
    assert pose["within_2deg_5cm"] == 1.0
    assert pose["rotation_deg"]["p95"] < 1.0 and pose["translation_m"]["p95"] < 0.03
    assert "pose" not in doc["descriptors"]["joint"]  # the paper's rule has no pose
    twins = doc["descriptors"]["default"]["by_twins"]  # no twins in this dataset
    assert list(twins) == ["unique"]
    assert twins["unique"]["correct"] + twins["unique"]["incorrect"] == doc["queries"]


def test_truth_poses_read_truth_or_sim(tmp_path):
    from semloc.evaluate.run import truth_poses
    from semloc.io.scan import ScanInfo, write_scan_info

    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    docs = [{"truth": {"pose": T.tolist()}}, {"sim": {"pose": (2 * np.eye(4)).tolist()}},
            {}, {"truth": {"pose": [[1, 2], [3, 4]]}}, {"truth": "x"}]  # fmt: skip
    dirs = []
    for k, extra in enumerate(docs):
        d = tmp_path / f"s{k}"
        write_scan_info(ScanInfo(path=d, name=f"s{k}", extra=extra))
        dirs.append(d)
    got = truth_poses(dirs)
    np.testing.assert_array_equal(got[0], T)
    np.testing.assert_array_equal(got[1], 2 * np.eye(4))
    assert got[2] is None and got[3] is None and got[4] is None
