"""The verified pose refined by ICP: `db query` on scan folders, `evaluate`'s pose errors."""

from __future__ import annotations

import json
import shutil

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


@pytest.mark.slow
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


def test_query_without_clouds_keeps_the_ransac_pose(tmp_path, dataset, capsys):
    """A database added with --no-clouds still answers, with the pose from the object
    centres and no refinement."""
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), str(dataset[2]), "--no-clouds"]) == 0
    capsys.readouterr()
    doc = _query(capsys, db, dataset[3])
    assert doc["accepted"] and doc["refinement"] is None and doc["pose"] is not None


@pytest.mark.slow
def test_answers_are_the_same_after_the_folders_are_deleted(tmp_path, dataset, capsys):
    copies = []
    for s in dataset[:4]:
        copies.append(tmp_path / "scans" / s.name)
        shutil.copytree(s, copies[-1])
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), *map(str, copies[:3])]) == 0
    capsys.readouterr()
    before = _query(capsys, db, dataset[3])
    assert before["refinement"] is not None  # the stored clouds decided
    for c in copies[:3]:
        shutil.rmtree(c)
    after = _query(capsys, db, dataset[3])
    assert after == before


@pytest.mark.slow
def test_evaluate_decides_as_db_query_does(tmp_path, dataset, capsys):
    """The leave-one-out evaluation and a database without the query run one code path:
    the same candidate, acceptance and pose for every query."""
    from semloc.evaluate.protocol import _LeaveOneOut
    from semloc.evaluate.run import cloud_source, load_places
    from semloc.matching.config import DEFAULT

    # evaluate_places's own query: its job for query i, without the other queries
    job = _LeaveOneOut(
        load_places(dataset), {"default": DEFAULT}, cloud_source(dataset), None, None
    )
    for i in (1, 4):
        db = tmp_path / f"without-{i}.db"
        others = [str(s) for k, s in enumerate(dataset) if k != i]
        assert main(["db", "add", str(db), *others]) == 0
        capsys.readouterr()
        doc = _query(capsys, db, dataset[i])
        o = job(i)["default"]
        assert doc["accepted"] == o.accepted and doc["candidates"][0]["place"] == o.best_place
        assert doc["refinement"]["covisible_overlap"] == pytest.approx(o.covisible, abs=1e-4)


@pytest.mark.slow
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


@pytest.mark.slow
def test_threads_give_the_same_answer(tmp_path, dataset, capsys, monkeypatch):
    """`db query --threads N`: the candidates aligned on 1 or 3 threads, one answer."""
    import semloc.matching as matching

    given = []

    class Recording(matching.Matcher):
        def __init__(self, config, threads=None):
            given.append(threads)
            super().__init__(config, threads=threads)

    monkeypatch.setattr(matching, "Matcher", Recording)
    db = tmp_path / "p.db"
    assert main(["db", "add", str(db), *map(str, dataset[:3])]) == 0
    capsys.readouterr()
    docs = []
    for n in ("1", "3"):
        assert main(["db", "query", str(db), str(dataset[3]), "--threads", n, "--json"]) == 0
        docs.append(json.loads(capsys.readouterr().out))
    assert given == [1, 3]  # the option reaches the align stage
    assert docs[0]["refinement"] is not None and len(docs[0]["candidates"]) >= 2
    assert docs[0] == docs[1]
    assert main(["db", "query", str(db), str(dataset[3]), "--threads", "0"]) == 1
