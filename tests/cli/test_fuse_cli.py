"""``semloc fuse SCAN``: a tiny scan folder fused end to end, and malformed inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semloc.cli.app import main
from semloc.io.atomic import write_json
from semloc.io.ply import read_ply, write_ply

W, H, F = 8, 6, 8.0
INTR = {"width": W, "height": H, "fx": F, "fy": F, "cx": (W - 1) / 2, "cy": (H - 1) / 2}


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _probs(left: int, right: int) -> np.ndarray:
    """(H, W, 37) float16: sunrgbd37 id ``left`` likely on the left half, ``right`` on the
    right half."""
    p = np.full((H, W, 37), 0.1 / 36, np.float32)
    p[:, : W // 2, left - 1] = 0.9
    p[:, W // 2 :, right - 1] = 0.9
    return p.astype(np.float16)


@pytest.fixture
def scan(tmp_path):
    """Points at the pixel centres of the z = 2 plane, one behind the camera; two frames
    from the identity pose (the second 1 m further back: same pixels)."""
    folder = tmp_path / "tiny"
    folder.mkdir()
    write_json(
        folder / "scan.json",
        {
            "format": "semloc-scan/1",
            "name": "tiny",
            "label_set": "sunrgbd37",
            "intrinsics": INTR,
            "depth_scale": 1000.0,
        },
    )
    rows, cols = np.mgrid[0:H, 0:W]
    z = 2.0
    pts = np.column_stack(
        [
            (cols.ravel() - INTR["cx"]) * z / F,
            (rows.ravel() - INTR["cy"]) * z / F,
            np.full(W * H, z),
        ]
    )
    pts = np.vstack([pts, [[0.0, 0.0, -1.0]]])
    colors = np.full((len(pts), 3), 200, np.uint8)
    write_ply(folder / "cloud.ply", pts, colors)
    (folder / "poses.txt").write_text(
        "# timestamp tx ty tz qx qy qz qw\n0.0 0 0 0 0 0 0 1\n1.0 0 0 -1 0 0 0 1\n"
    )
    sem = folder / "semantics"
    sem.mkdir()
    np.savez(sem / "000000.npz", probs=_probs(5, 7))
    np.savez(sem / "000001.npz", probs=_probs(5, 7))
    return folder


def test_fuse_writes_labels_probs_and_summary(scan, capsys):
    code, out, err = _run(capsys, "fuse", scan, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["frames_used"] == 2 and doc["frames_skipped"] == 0
    assert doc["points_observed"] == W * H
    cloud = read_ply(scan / "fused.ply", require=("label", "confidence"))
    assert len(cloud) == W * H + 1
    labels = cloud.properties["label"]
    cols = np.tile(np.arange(W), H)
    expected = np.where(cols < W // 2, 5, 7)
    assert labels[:-1].tolist() == expected.tolist()
    assert labels[-1] == 0 and cloud.properties["confidence"][-1] == 0
    p = 0.9**2
    q = (0.1 / 36) ** 2
    conf = p / (p + 36 * q)
    np.testing.assert_allclose(cloud.properties["confidence"][:-1], conf, rtol=1e-3)
    assert doc["mean_confidence"] == pytest.approx(conf, rel=1e-3)
    assert (cloud.colors == 200).all()
    probs = np.load(scan / "fused_probs.npy")
    assert probs.shape == (W * H + 1, 37) and probs.dtype == np.float16
    np.testing.assert_allclose(probs[-1].astype(float), 1 / 37, rtol=1e-3)
    assert not [f for f in scan.iterdir() if f.name.endswith(".tmp")]


def _one_error_line(code, out, err, name):
    assert code == 1
    assert out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert name in lines[0]
    assert "Traceback" not in err
    return lines[0]


def _nothing_written(scan):
    assert not (scan / "fused.ply").exists()
    assert not (scan / "fused_probs.npy").exists()


def test_pose_count_mismatch(scan, capsys):
    with open(scan / "poses.txt", "a") as fh:
        fh.write("2.0 0 0 0 0 0 0 1\n")
    line = _one_error_line(*_run(capsys, "fuse", scan), "semantics")
    assert "2 .npz files for 3 poses" in line
    _nothing_written(scan)


def test_missing_intrinsics(scan, capsys):
    doc = json.loads((scan / "scan.json").read_text())
    del doc["intrinsics"]
    write_json(scan / "scan.json", doc)
    line = _one_error_line(*_run(capsys, "fuse", scan), "scan.json")
    assert "intrinsics" in line
    _nothing_written(scan)


def test_wrong_class_count(scan, capsys):
    np.savez(scan / "semantics" / "000001.npz", probs=np.full((H, W, 40), 0.025, np.float16))
    line = _one_error_line(*_run(capsys, "fuse", scan), "000001.npz")
    assert "(H, W, 37)" in line and "40" in line
    _nothing_written(scan)


def test_nan_probabilities(scan, capsys):
    p = _probs(5, 7)
    p[1, 1, 3] = np.nan
    np.savez(scan / "semantics" / "000000.npz", probs=p)
    line = _one_error_line(*_run(capsys, "fuse", scan), "000000.npz")
    assert "NaN" in line
    _nothing_written(scan)


def test_missing_probs_key_and_bad_quaternion(scan, capsys):
    np.savez(scan / "semantics" / "000000.npz", scores=_probs(5, 7))
    line = _one_error_line(*_run(capsys, "fuse", scan), "000000.npz")
    assert "'probs'" in line
    (scan / "poses.txt").write_text("0.0 0 0 0 0 0 0 2\n1.0 0 0 0 0 0 0 1\n")
    line = _one_error_line(*_run(capsys, "fuse", scan), "poses.txt")
    assert "quaternion" in line
    _nothing_written(scan)


def test_depth_images_are_used(scan, capsys):
    from PIL import Image

    depth = scan / "depth"
    depth.mkdir()
    # frame 0: the plane is measured at 2 m on the left half only; frame 1: no readings
    d0 = np.zeros((H, W), np.uint16)
    d0[:, : W // 2] = 2000
    Image.fromarray(d0).save(depth / "000000.png")
    Image.fromarray(np.zeros((H, W), np.uint16)).save(depth / "000001.png")
    code, out, err = _run(capsys, "fuse", scan, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["depth"] is True
    assert doc["points_observed"] == W * H // 2
    labels = read_ply(scan / "fused.ply").properties["label"]
    cols = np.tile(np.arange(W), H)
    assert labels[:-1].tolist() == np.where(cols < W // 2, 5, 0).tolist()


def test_bench_fusion_json(capsys):
    code, out, err = _run(
        capsys,
        "bench",
        "fusion",
        "--points",
        20000,
        "--frames",
        2,
        "--reference-frames",
        2,
        "--json",
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["points"] == 20000 and doc["frames"] == 2
    assert doc["frames_per_s"] > 0 and doc["peak_memory_mb"] > 0
    assert doc["speedup_vs_reference"] > 0
    assert 0 < doc["mean_visible_share"] < 1
    # same update, different visibility details (splat): labels mostly agree
    assert doc["label_agreement_with_reference"] > 0.9


def _depth_camera(scan, *, record: bool = True, width: int = 4):
    """A 4x3 depth camera whose principal point sits one pixel left of the scaled colour
    camera's (scaled cx would be 1.5): depth columns 0..2 read 2 m, column 3 nothing. The
    second frame's depth image holds no readings."""
    from PIL import Image

    dw, dh = 4, 3
    if record:
        doc = json.loads((scan / "scan.json").read_text())
        doc["depth_intrinsics"] = {"width": width, "height": dh, "fx": 4.0, "fy": 4.0,
                                   "cx": 0.5, "cy": 1.0}  # fmt: skip
        write_json(scan / "scan.json", doc)
    (scan / "depth").mkdir()
    d = np.zeros((dh, dw), np.uint16)
    d[:, :3] = 2000
    Image.fromarray(d).save(scan / "depth" / "000000.png")
    Image.fromarray(np.zeros((dh, dw), np.uint16)).save(scan / "depth" / "000001.png")


def _observed_columns(scan) -> list[int]:
    labels = read_ply(scan / "fused.ply").properties["label"][:-1].reshape(H, W)
    seen = labels > 0
    assert (seen == seen[0]).all()  # the same columns in every row
    return np.flatnonzero(seen[0]).tolist()


def test_fuse_projects_with_depth_intrinsics(scan, capsys):
    # colour column c lies at depth column floor(0.5 c - 0.75) with the depth camera's own
    # intrinsics: c = 0, 1 fall outside the depth image, c = 2..7 read 2 m (visible).
    # Scaling the colour pixel instead reads column floor((c + 0.5) / 2): c = 6, 7 would
    # read column 3 (no reading) and c = 0, 1 column 0 (2 m) -- the wrong pixels.
    _depth_camera(scan)
    code, out, err = _run(capsys, "fuse", scan, "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["depth"] is True and doc["depth_intrinsics"] is True
    assert _observed_columns(scan) == [2, 3, 4, 5, 6, 7]


def test_fuse_scales_colour_camera_without_depth_intrinsics(scan, capsys):
    _depth_camera(scan, record=False)
    code, out, err = _run(capsys, "fuse", scan, "--json")
    assert code == 0, err
    assert json.loads(out)["depth_intrinsics"] is False
    assert _observed_columns(scan) == [0, 1, 2, 3, 4, 5]


def test_depth_image_size_disagrees_with_depth_intrinsics(scan, capsys):
    _depth_camera(scan, width=5)
    line = _one_error_line(*_run(capsys, "fuse", scan), "000000.png")
    assert "depth_intrinsics" in line and "4x3" in line
    _nothing_written(scan)


def test_fuse_regularise_crf_keeps_raw_probs(scan, capsys):
    code, out, err = _run(capsys, "fuse", scan, "--regularise", "crf", "--size-prior", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert set(doc["regularise"]) == {"crf", "size_prior"}
    raw = np.load(scan / "fused_probs_raw.npy")
    probs = np.load(scan / "fused_probs.npy")
    assert raw.shape == probs.shape == (W * H + 1, 37)
    # the two halves are clean: the CRF keeps every label, the raw file is the fusion's
    labels = read_ply(scan / "fused.ply").properties["label"]
    cols = np.tile(np.arange(W), H)
    assert labels[:-1].tolist() == np.where(cols < W // 2, 5, 7).tolist()
    p, q = 0.9**2, (0.1 / 36) ** 2
    np.testing.assert_allclose(raw[:-1].max(axis=1).astype(float), p / (p + 36 * q), rtol=1e-3)
    assert not [f for f in scan.iterdir() if f.name.endswith(".tmp")]
    # fusing again without regularisation removes the stale raw file
    assert _run(capsys, "fuse", scan)[0] == 0
    assert not (scan / "fused_probs_raw.npy").exists()


@pytest.mark.parametrize(
    "args, name",
    [
        (["--regularise", "dense"], "--regularise"),
        (["--regularise", "crf", "--crf-k", "0"], "k"),
        (["--regularise", "crf", "--crf-iterations", "-2"], "iterations"),
        (["--regularise", "crf", "--crf-segment-weight", "-1"], "w_segment"),
        (["--confidence-temperature", "0"], "--confidence-temperature"),
        (["--floor", "2"], "--floor"),
        # an option of a stage that does not run
        (["--size-prior-weight", "0.5"], "--size-prior-weight"),
        (["--crf-k", "4"], "--crf-k"),
        (["--size-prior", "--crf-segment-weight", "2"], "--crf-segment-weight"),
    ],
)
def test_fuse_bad_regularisation_options(scan, capsys, args, name):
    _one_error_line(*_run(capsys, "fuse", scan, *args), name)
    _nothing_written(scan)


def test_confidence_weighting_discounts_an_unsure_frame():
    from semloc.fusion import FusionConfig, frame_weight, fuse_frames

    # one confident frame says chair, one unsure frame says table a little more strongly
    # than chance; weighted, the confident frame decides
    pts = np.array([[0.0, 0.0, 2.0]])
    sure = np.full((1, 1, 37), 0.02 / 36, np.float32)
    sure[..., 4] = 0.98
    unsure = np.full((1, 1, 37), 0.5 / 35, np.float32)
    unsure[..., 6] = 0.3
    unsure[..., 4] = 0.2
    K = (1.0, 1.0, 0.0, 0.0)
    frames = [(np.eye(4), sure, None), (np.eye(4), unsure, None)] * 1
    plain, _ = fuse_frames(pts, frames, K, 1, 1, FusionConfig(engine="numpy"))
    weighted, _ = fuse_frames(
        pts, frames, K, 1, 1, FusionConfig(engine="numpy", confidence_temperature=0.1)
    )
    w_sure, w_unsure = frame_weight(sure, 0.1), frame_weight(unsure, 0.1)
    assert w_sure == pytest.approx(np.exp(-0.02 / 0.1), rel=1e-5)
    assert w_unsure == pytest.approx(np.exp(-0.7 / 0.1), rel=1e-5)
    # log-odds chair : table = w_sure log(0.98 / (0.02/36)) + w_unsure log(0.2 / 0.3)
    want = w_sure * np.log(0.98 / (0.02 / 36)) + w_unsure * np.log(0.2 / 0.3)
    got = np.log(weighted[0, 4] / weighted[0, 6])
    assert got == pytest.approx(want, rel=1e-3)
    assert np.log(plain[0, 4] / plain[0, 6]) == pytest.approx(
        np.log(0.98 / (0.02 / 36)) + np.log(0.2 / 0.3), rel=1e-3
    )
    assert frame_weight(sure, None) == 1.0


def test_cross_view_agreement_counts_frames_that_disagree(scan, capsys):
    from semloc.bench.labels import cross_view_agreement

    assert _run(capsys, "fuse", scan)[0] == 0
    doc = cross_view_agreement(scan, frame_step=1)
    assert doc["agreement"] == 1.0 and 0 < doc["pixels"] <= 2 * W * H
    assert doc["histogram"] == {"chair": 0.5, "table": 0.5}
    # the second frame now says table on the left half too: its chair pixels disagree
    np.savez(scan / "semantics" / "000001.npz", probs=_probs(7, 7))
    again = cross_view_agreement(scan, frame_step=1)
    assert again["pixels"] == doc["pixels"]
    assert 0.6 < again["agreement"] < 0.9


def test_bench_labels_rejects_unknown_variants(capsys):
    code, out, err = _run(capsys, "bench", "labels", "--variants", "crf,dense")
    _one_error_line(code, out, err, "--variants")
