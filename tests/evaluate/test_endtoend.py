"""The end-to-end pipeline pieces: fused labels rendered into a frame, a tiny demo."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semloc.cli.app import main
from semloc.evaluate.endtoend import fused_label_image

K = (10.0, 10.0, 3.5, 2.5)  # an 8 x 6 camera


def test_fused_label_image_nearest_point_and_depth():
    # two points on the ray through pixel (u, v) = (2, 1), at 1 m and 2 m (x = (u - cx) z
    # / fx), and one at 3 m through pixel (6, 4)
    z1, z2 = 1.0, 2.0
    u, v = 2.0, 1.0
    p1 = [(u - K[2]) * z1 / K[0], (v - K[3]) * z1 / K[1], z1]
    p2 = [(u - K[2]) * z2 / K[0], (v - K[3]) * z2 / K[1], z2]
    far = [(6 - K[2]) * 3 / K[0], (4 - K[3]) * 3 / K[1], 3.0]
    pts = np.array([p2, p1, far])
    out = fused_label_image(pts, np.array([7, 5, 9]), np.eye(4), K, (8, 6), (8, 6))
    assert out[1, 2] == 5  # the nearer point wins
    assert out[4, 6] == 9
    assert (out > 0).sum() == 2
    # a depth image that sees only the far surface at (1, 2): the point at 2 m is kept
    depth = np.zeros((6, 8), np.float32)
    depth[1, 2] = 2.0
    out = fused_label_image(pts, np.array([7, 5, 9]), np.eye(4), K, (8, 6), (8, 6), depth)
    assert out[1, 2] == 7 and out[4, 6] == 0
    # at half resolution the labels land in the covering pixel
    half = fused_label_image(pts, np.array([7, 5, 9]), np.eye(4), K, (8, 6), (4, 3))
    assert half[0, 1] == 5 and half[2, 3] == 9


@pytest.mark.slow
def test_demo_end_to_end_small(tmp_path, capsys):
    out = tmp_path / "demo"
    # one cheap baseline: the oracle and appearance have tests of their own
    code = main(["demo", "--out", str(out), "--rooms", "3", "--scans", "2", "--frames", "4",
                 "--workers", "1", "--baselines", "geometry", "--json"])  # fmt: skip
    assert code == 0
    doc = json.loads(capsys.readouterr().out)
    seg = doc["segmentation"]
    assert 0 < seg["single_frame_miou"] <= 1 and 0 < seg["fused_miou"] <= 1
    assert seg["pixels"] > 0
    # floors (measured: single-frame mIoU 41.2%, fused 44.3%, fused pixels 73.1% right,
    # default 3 of 6): fusion must help, and the default must decide half the queries
    assert seg["fused_miou"] > seg["single_frame_miou"]
    assert seg["fused_accuracy"] > seg["single_frame_accuracy"] and seg["fused_accuracy"] > 0.6
    assert doc["descriptors"]["default"]["accuracy"] >= 0.5
    assert {"bosw", "boswp", "joint", "graph", "default", "geometry"} <= doc["descriptors"].keys()
    assert "by_lighting" in doc["descriptors"]["default"]
    page = (out / "report.html").read_text()
    assert "simulated segmentation" in page and "Confusion of the fused labels" in page
    assert (out / "dataset").is_dir()
