"""evaluate --baselines: rows in the same table and entries under the JSON's descriptors."""

from __future__ import annotations

import json

import pytest

from semloc.cli.app import main
from semloc.evaluate.report import cell_rows, report_tables, table_rows

METHOD_KEYS = {"correct", "incorrect", "accuracy", "by_condition", "by_case", "config"}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("bl") / "ds"
    assert main(["sim", str(out), "--rooms", "4", "--scans", "2", "--seed", "3"]) == 0
    return out


def test_geometry_and_oracle_rows_and_json_keys(dataset, capsys, tmp_path):
    capsys.readouterr()
    code = main(["evaluate", str(dataset), "--baselines", "geometry,oracle", "--workers", "1",
                 "--out", str(tmp_path / "rep"), "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    d = doc["descriptors"]
    assert {"bosw", "boswp", "joint", "graph", "default", "geometry", "oracle"} <= d.keys()
    for name in ("default", "geometry", "oracle"):
        assert METHOD_KEYS <= d[name].keys(), name
        assert "recall@1" in d[name]
        n = d[name]["correct"] + d[name]["incorrect"]
        assert n == doc["queries"]
        assert sum(c["correct"] + c["incorrect"] for c in d[name]["cells"].values()) == n
    assert d["geometry"]["config"]["method"] == "geometry (scan context)"
    assert d["geometry"]["baseline"]["bytes_per_place"] == 20 * 60 * 4 + 20 * 4
    assert d["oracle"]["config"] == d["default"]["config"]
    # the ground-truth labels (no simulated mislabelling) do no worse than the labels
    assert d["oracle"]["accuracy"] >= d["default"]["accuracy"] - 0.15
    assert doc["cell_facets"] == ["twins"]  # point-sampled scans: no lighting, viewpoint
    names = [r[0] for r in table_rows(doc)]
    assert names[-2:] == ["geometry", "oracle"]
    head, rows = cell_rows(doc)
    assert head[2:] == list(d) and {r[0] for r in rows} <= {"aliased", "unique"}
    page = (tmp_path / "rep" / "report.html").read_text()
    assert "Every method by twins" in page and "<td>oracle</td>" in page
    assert "By condition" not in page  # the facets replace it
    assert [k for k, _ in report_tables(doc)] == ["by_case", "by_twins"]


def test_unknown_baseline_is_one_line_and_exit_1(dataset, capsys):
    code = main(["evaluate", str(dataset), "--baselines", "geometry,sift", "--json"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "sift" in err[0] and "--baselines" in err[0]


def test_appearance_needs_rgb_images(dataset, capsys):
    pytest.importorskip("cv2")
    code = main(["evaluate", str(dataset), "--baselines", "appearance", "--json"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rgb" in err[0]


@pytest.mark.slow
def test_appearance_on_rendered_scans(tmp_path, capsys):
    pytest.importorskip("cv2")
    ds = tmp_path / "r"
    assert main(["sim", str(ds), "--render", "--rooms", "3", "--scans", "2", "--frames", "6",
                 "--seed", "5", "--workers", "1"]) == 0  # fmt: skip
    capsys.readouterr()
    code = main(["evaluate", str(ds), "--baselines", "appearance,geometry,oracle",
                 "--workers", "1", "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    a = doc["descriptors"]["appearance"]
    assert METHOD_KEYS <= a.keys()
    assert a["config"]["method"] == "appearance"
    info = a["baseline"]
    assert all(w > 10 for w in info["vocabulary_words"]) and info["bytes_per_place"] > 0
    assert set(doc["cell_facets"]) == {"lighting", "viewpoint", "twins"}
    assert "lighting" in next(iter(a["cells"])) or " / " in next(iter(a["cells"]))
