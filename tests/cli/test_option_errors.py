"""One error contract for every option family: a bad option or config value is exit 1
with one line on stderr naming the option, never a traceback, and no output written."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.io.atomic import write_json
from semloc.io.ply import write_ply

INTR = {"width": 8, "height": 6, "fx": 5.0, "fy": 5.0, "cx": 4.0, "cy": 3.0}


@pytest.fixture
def scan(tmp_path):
    """A tiny scan folder: a plane of points, one pose, one frame of probabilities."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    write_json(folder / "scan.json", {"format": "semloc-scan/1", "name": "tiny",
               "label_set": "sunrgbd37", "intrinsics": INTR, "depth_scale": 1000.0})  # fmt: skip
    rows, cols = np.mgrid[0:6, 0:8]
    pts = np.column_stack([(cols.ravel() - 4) * 0.4, (rows.ravel() - 3) * 0.4, np.full(48, 2.0)])
    write_ply(folder / "cloud.ply", pts, np.full((48, 3), 200, np.uint8))
    (folder / "poses.txt").write_text("0.0 0 0 0 0 0 0 1\n")
    (folder / "semantics").mkdir()
    np.savez(folder / "semantics" / "000000.npz", probs=np.full((6, 8, 37), 1 / 37, np.float16))
    (folder / "rgb").mkdir()
    Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(folder / "rgb" / "000000.png")
    return folder


def _one_line_error(capsys, args, *names):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    assert code == 1, (args, out, err)
    assert "Traceback" not in err and err.count("\n") == 1, err
    for name in names:
        assert name in err, (name, err)
    return err


@pytest.mark.parametrize(
    "extra,names",
    [
        (["--floor", "2"], ["floor"]),
        (["--splat", "0"], ["splat"]),
        (["--confidence-temperature", "-1"], ["temperature"]),
        (["--regularise", "crf", "--crf-k", "0"], ["k"]),
        (["--regularise", "blur"], ["--regularise"]),
    ],
)
def test_fuse_options(scan, capsys, extra, names):
    _one_line_error(capsys, ["fuse", scan, *extra], *names)
    assert not (scan / "fused.ply").exists()  # nothing half-written


def test_segment_options(scan, tmp_path, capsys):
    _one_line_error(capsys, ["segment", scan, "--model", "sim", "--tta", "flop"], "--tta")
    _one_line_error(capsys, ["segment", scan, "--model", "onnx:" + str(tmp_path / "no.onnx")],
                    "no.onnx")  # fmt: skip
    params = tmp_path / "p.json"
    params.write_text(json.dumps({"region_weight": [0.9, 0.1]}))
    # checked even when every frame is already done
    _one_line_error(capsys, ["segment", scan, "--model", f"sim:{params}"], "region_weight")
    params.write_text('{"a": ' * 5000 + "1" + "}" * 5000)
    _one_line_error(capsys, ["segment", scan, "--model", f"sim:{params}"], str(params))


def test_match_config_options(scan, tmp_path, capsys):
    cfg = tmp_path / "cfg.json"
    cfg.write_text(json.dumps({"align": {"screen": {"abandon": 2}}}))
    _one_line_error(capsys, ["evaluate", tmp_path, "--config", cfg], "abandon", str(cfg))
    cfg.write_text("[" * 10000)
    _one_line_error(capsys, ["evaluate", tmp_path, "--config", cfg], str(cfg))


def test_bench_and_sim_options(tmp_path, capsys):
    _one_line_error(capsys, ["bench", "query", "--sizes", "0"], "--sizes")
    _one_line_error(capsys, ["bench", "query", "--dense", "--sizes", "ten"], "--sizes")
    _one_line_error(capsys, ["sim", tmp_path / "s", "--partial", "0.7,0.2"], "--partial")


def test_segment_refuses_a_frame_count_off_its_poses_and_labels_beyond_the_set(scan, capsys):
    # the fixture's scan has one rgb image and one pose: a second pose, no second image
    (scan / "poses.txt").write_text("0.0 0 0 0 0 0 0 1\n1.0 0 0 0 0 0 0 1\n")
    (scan / "semantics" / "000000.npz").unlink()
    err = _one_line_error(capsys, ["segment", scan, "--model", "sim"], "1 images for 2 poses")
    assert "rgb" in err and not list((scan / "semantics").glob("*.npz"))
    (scan / "poses.txt").write_text("0.0 0 0 0 0 0 0 1\n")
    (scan / "labels").mkdir()
    Image.fromarray(np.full((6, 8), 1500, np.uint16)).save(scan / "labels" / "000000.png")
    _one_line_error(capsys, ["segment", scan, "--model", "sim"], "label 1500", "000000.png")
    assert not list((scan / "semantics").glob("*.npz"))


def test_sim_segmenter_parameters_must_be_finite(scan, tmp_path, capsys):
    (scan / "semantics" / "000000.npz").unlink()
    (tmp_path / "p.json").write_text('{"noise": NaN}')  # every probability would be NaN
    _one_line_error(capsys, ["segment", scan, "--model", f"sim:{tmp_path / 'p.json'}"], "noise")
    assert not list((scan / "semantics").glob("*.npz"))
