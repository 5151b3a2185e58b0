"""End to end on labelled nyu40 scan folders written here, not by the simulator.

They mimic a ScanNet export: an ascii PLY with ``ushort label`` in NYU40 ids (including
the 38-40 "other*" classes and 0), colours, and a hand-written scan.json.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from semloc.cli.app import main

# (nyu40 id, centre x, y, z, size x, y, z): a small office, laid out by hand
OFFICE = [
    (14, 1.0, 1.0, 0.75, 1.4, 0.7, 0.05),  # desk
    (5, 1.0, 1.6, 0.45, 0.45, 0.45, 0.05),  # chair at the desk
    (14, 3.5, 1.0, 0.75, 1.4, 0.7, 0.05),  # desk
    (5, 3.5, 1.6, 0.45, 0.45, 0.45, 0.05),  # chair
    (10, 0.3, 3.5, 1.0, 0.35, 0.9, 2.0),  # bookshelf
    (35, 1.6, 0.9, 0.95, 0.2, 0.2, 0.35),  # lamp on the desk
    (25, 3.3, 0.9, 1.0, 0.6, 0.1, 0.4),  # television (monitor)
    (3, 4.6, 3.6, 0.45, 0.6, 0.5, 0.9),  # cabinet
    (39, 2.4, 3.7, 0.4, 0.8, 0.4, 0.8),  # otherfurniture: no word
]
# a different room: a bedroom
BEDROOM = [
    (4, 2.0, 2.0, 0.3, 2.0, 1.6, 0.6),  # bed
    (32, 0.7, 1.0, 0.3, 0.5, 0.45, 0.6),  # night stand
    (32, 3.3, 1.0, 0.3, 0.5, 0.45, 0.6),  # night stand
    (18, 1.5, 1.3, 0.65, 0.5, 0.3, 0.15),  # pillow
    (18, 2.5, 1.3, 0.65, 0.5, 0.3, 0.15),  # pillow
    (17, 4.2, 3.5, 0.5, 1.0, 0.5, 1.0),  # dresser
    (35, 0.7, 1.0, 0.75, 0.2, 0.2, 0.3),  # lamp
    (40, 3.0, 3.8, 1.2, 0.3, 0.2, 0.3),  # otherprop: no word
]


def _box_points(rng, centre, size, spacing=0.02):
    """Points on the faces of an axis-aligned box, about ``spacing`` apart."""
    c, s = np.asarray(centre), np.asarray(size)
    pts = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        nu, nv = max(int(s[u] / spacing), 2), max(int(s[v] / spacing), 2)
        gu, gv = np.meshgrid(np.linspace(-0.5, 0.5, nu), np.linspace(-0.5, 0.5, nv))
        for side in (-0.5, 0.5):
            p = np.zeros((gu.size, 3))
            p[:, u], p[:, v], p[:, axis] = gu.ravel(), gv.ravel(), side
            pts.append(c + p * s)
    p = np.concatenate(pts)
    return p + rng.normal(0, 0.002, p.shape)


def _write_ascii_ply(path: Path, points: np.ndarray, labels: np.ndarray) -> None:
    """An ascii PLY as ScanNet-style tools write it: float xyz, uchar colours (grey),
    ushort label (one ``savetxt`` for all rows: plyfile writes ascii row by row)."""
    head = [
        "ply", "format ascii 1.0", f"element vertex {len(points)}",
        "property float x", "property float y", "property float z",
        "property uchar red", "property uchar green", "property uchar blue",
        "property ushort label", "end_header",
    ]  # fmt: skip
    with open(path, "w") as f:
        f.write("\n".join(head) + "\n")
        rows = np.column_stack([points, np.full((len(points), 3), 128), labels])
        np.savetxt(f, rows, fmt=["%.7g"] * 3 + ["%d"] * 4)


def _write_scan(folder: Path, name: str, place: str, layout, yaw: float, shift, seed: int):
    rng = np.random.default_rng(seed)
    pts, labs = [], []
    floor = np.column_stack([rng.uniform(0, 5, 20000), rng.uniform(0, 4.2, 20000), np.zeros(20000)])
    pts.append(floor)
    labs.append(np.full(len(floor), 2))  # floor: no word
    for lab, *rest in layout:
        p = _box_points(rng, rest[:3], rest[3:])
        pts.append(p)
        labs.append(np.full(len(p), lab))
    p = np.concatenate(pts)
    lab = np.concatenate(labs).astype(np.uint16)
    lab[rng.random(len(lab)) < 0.005] = 0  # unannotated points
    c, s = np.cos(yaw), np.sin(yaw)
    p = p @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.asarray(shift)
    folder.mkdir(parents=True)
    _write_ascii_ply(folder / "cloud.ply", p.astype(np.float32), lab)
    doc = {"format": "semloc-scan/1", "name": name, "place": place, "label_set": "nyu40"}
    (folder / "scan.json").write_text(json.dumps(doc))


@pytest.fixture(scope="module")
def nyu_dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("nyu")
    _write_scan(root / "office-1", "office-1", "office", OFFICE, 0.0, [0, 0, 0], 1)
    _write_scan(root / "office-2", "office-2", "office", OFFICE, 1.1, [3.0, -2.0, 0.1], 2)
    _write_scan(root / "bedroom-1", "bedroom-1", "bedroom", BEDROOM, 0.4, [1, 1, 0], 3)
    return root


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_check_and_describe(nyu_dataset, capsys):
    code, _, err = _run(capsys, "check", nyu_dataset / "office-1")
    assert code == 0, err
    code, out, err = _run(capsys, "describe", nyu_dataset / "office-1", "--json")
    assert code == 0, err
    summary = json.loads(out)
    place = json.loads((nyu_dataset / "office-1" / "place.json").read_text())
    # 8 objects: desk, chair, desk, chair, bookshelf, lamp, television, cabinet;
    # otherfurniture (39), the floor and unannotated points count for no word
    assert summary["objects"] == 8
    words = sorted(o["word"] for o in place["objects"])
    assert words == sorted(
        ["desk", "chair", "desk", "chair", "bookshelf", "lamp", "television", "cabinet"]
    )
    # BoSW counts the points of objects, per word
    desk = place["words"].index("desk")
    desk_points = sum(o["points"] for o in place["objects"] if o["word"] == "desk")
    assert place["bosw"][desk] == desk_points > 0
    assert sum(place["bosw"]) == sum(o["points"] for o in place["objects"])


@pytest.mark.slow
def test_db_add_and_query(nyu_dataset, tmp_path, capsys):
    db = tmp_path / "places.db"
    code, _, err = _run(
        capsys, "db", "add", db, nyu_dataset / "office-1", nyu_dataset / "bedroom-1"
    )
    assert code == 0, err
    code, out, err = _run(capsys, "db", "query", db, nyu_dataset / "office-2", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["query"] == "office-2"
    assert doc["match"] == "office" and doc["accepted"] is True
    assert doc["candidates"][0]["scan"] == "office-1"
    for key in ("z_sw", "z_swp", "L_sw", "L_swp", "L"):
        assert key in doc["candidates"][0]
    # office-2 is office-1 turned by 1.1 rad and shifted: the verified pose says so
    pose = np.asarray(doc["pose"])
    c, s = np.cos(-1.1), np.sin(-1.1)
    np.testing.assert_allclose(pose[:2, :2], [[c, -s], [s, c]], atol=0.03)


@pytest.mark.slow
def test_evaluate(nyu_dataset, tmp_path, capsys):
    code, out, err = _run(capsys, "evaluate", nyu_dataset, "--json", "--out", tmp_path / "ev")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["queries"] == 3
    default = doc["descriptors"]["default"]
    # both offices find each other; the bedroom has no other scan and is called new
    assert default["correct"] == 3 and default["accuracy"] == 1.0
    assert (tmp_path / "ev" / "pr_curve.png").stat().st_size > 0
    assert (tmp_path / "ev" / "report.html").read_text().startswith("<!doctype html>")
