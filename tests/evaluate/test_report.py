"""Report: self-contained HTML, PNG plots."""

from __future__ import annotations

import base64
import re
import struct

import numpy as np
import pytest

from semloc.descriptors import pair_edges
from semloc.evaluate.protocol import evaluate_places, summarise
from semloc.evaluate.report import (
    TABLE_HEAD,
    condition_rows,
    html_report,
    pr_curve_png,
    table_rows,
    topdown_png,
)
from semloc.labels import N_WORDS, WORDS
from semloc.matching.config import ALL_DESCRIPTORS, DEFAULT, AcceptConfig, MatchConfig, RankConfig
from semloc.types import Objects, ScanDescription

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
W = {w: k for k, w in enumerate(WORDS)}


def _png_size(png: bytes) -> tuple[int, int]:
    assert png[:8] == PNG_MAGIC
    assert png[12:16] == b"IHDR"
    return struct.unpack(">II", png[16:24])


def _objects(seed: int, n: int = 6) -> Objects:
    rng = np.random.default_rng(seed)
    words = rng.choice([W["chair"], W["table"], W["bed"], W["lamp"]], n).astype(np.int16)
    return Objects(words, rng.uniform(0, 5, (n, 3)), rng.uniform(0.2, 0.8, n), np.full(n, 50))


def _place(
    objs: Objects, scan: str, place: str, condition: str | None, shift=0.0
) -> ScanDescription:
    moved = Objects(objs.words, objs.centers + shift, objs.radii, objs.counts)
    bosw = np.bincount(objs.words, weights=objs.counts, minlength=N_WORDS)
    return ScanDescription(
        scan, place, bosw, np.zeros((N_WORDS, N_WORDS)), moved, pair_edges(moved),
        condition=condition,
    )  # fmt: skip


@pytest.fixture(scope="module")
def evaluation():
    a, b, c = _objects(0), _objects(1), _objects(2)
    places = [
        _place(a, "a1", "A", "full"), _place(a, "a2", "A", "partial", shift=1.5),
        _place(b, "b1", "B", "full"), _place(b, "b2", "B", "full", shift=-2.0),
        _place(c, "c1", "C", "partial"),
    ]  # fmt: skip
    zsum = MatchConfig(
        rank=RankConfig(weighting="idf", tf="sqrt", fusion="zsum", descriptors=ALL_DESCRIPTORS),
        accept=AcceptConfig(rule="margin", min_score=-1e9, min_margin=-1e9),
    )
    return evaluate_places(places, {"default": DEFAULT, "zsum <all>": zsum})


def test_pr_curve_png_is_a_png(evaluation):
    png = pr_curve_png(evaluation)
    w, h = _png_size(png)
    assert w > 100 and h > 100


def test_topdown_png_is_a_png():
    rng = np.random.default_rng(0)
    points = rng.uniform(0, 5, (500, 3))
    words = rng.integers(-1, N_WORDS, 500)  # -1: no word, drawn grey
    objs = _objects(3)
    png = topdown_png(points, words, objs, pair_edges(objs), title="room <1>")
    w, h = _png_size(png)
    assert w > 100 and h > 100
    # no objects, no edges, fewer points than max_points
    png = topdown_png(points[:10], words[:10], Objects.empty(), np.empty((0, 3)))
    assert png[:8] == PNG_MAGIC


def test_html_report_is_self_contained(evaluation):
    summary = summarise(evaluation)
    png = pr_curve_png(evaluation)
    page = html_report(
        summary, [("PR <curve>", png)], title="eval & <test>", notes=["note <b>1</b>"]
    )
    assert page.startswith("<!doctype html>") and page.rstrip().endswith("</html>")
    assert page.count("<table>") == 3  # accuracy, by case, by condition
    # nothing fetched from elsewhere: every src is an inline PNG, no scripts, no links
    srcs = re.findall(r"""src\s*=\s*["']([^"']*)""", page)
    assert len(srcs) == 1 and srcs[0].startswith("data:image/png;base64,")
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == png
    assert not re.search(r"https?://", page)
    assert "<script" not in page and "<link" not in page and "@import" not in page
    # user text is escaped
    assert "<title>eval &amp; &lt;test&gt;</title>" in page
    assert "note &lt;b&gt;1&lt;/b&gt;" in page and "<b>1</b>" not in page
    assert "zsum &lt;all&gt;" in page and "zsum <all>" not in page
    assert "PR &lt;curve&gt;" in page
    assert f"{summary['queries']} leave-one-out queries" in page


def test_html_report_tables_hold_the_summary(evaluation):
    summary = summarise(evaluation)
    rows = table_rows(summary)
    assert [r[0] for r in rows] == ["default", "zsum <all>"]
    for r, e in zip(rows, summary["descriptors"].values()):
        assert len(r) == len(TABLE_HEAD)
        assert r[1:3] == [str(e["correct"]), str(e["incorrect"])]
        assert r[3] == f"{100 * e['accuracy']:.1f}%"
    # the accept-all method calls the new place c1 known: 4 of 5 at best
    zsum = summary["descriptors"]["zsum <all>"]
    assert zsum["by_case"]["new"] == {"correct": 0, "incorrect": 1, "accuracy": 0.0}
    head, cond = condition_rows(summary)
    assert head == ["method", "full", "partial"]
    page = html_report(summary, [])
    for r in rows:
        cells = "".join(f"<td>{c}</td>" for c in r).replace("<all>", "&lt;all&gt;")
        assert cells in page
    for r in cond:
        assert r[1] in page and r[2] in page
    assert "<img" not in page
