"""Test-time augmentation: flip and scales, on an ONNX model the test builds."""

from __future__ import annotations

import json

import numpy as np
import pytest

from semloc.cli.app import main
from semloc.errors import InputError
from semloc.segment.base import Frame, SegmentOptions
from semloc.segment.tta import TtaConfig, TtaSegmenter, parse_tta, transform_frame, with_tta

onnx = pytest.importorskip("onnx", reason="the onnx package builds the test model")
pytest.importorskip("onnxruntime", reason="needs the onnx extra: pip install 'semloc[onnx]'")

from onnx import TensorProto, helper  # noqa: E402


def edge_model(path, n_out=37, seed=0):
    """A 1x3 convolution (padding 1 left and right) of the image into n_out logits: its
    output at a pixel depends on the pixels left and right of it differently, so the
    mirrored pass gives another answer. Dynamic height and width, NCHW float32."""
    rng = np.random.default_rng(seed)
    wt = rng.normal(0, 4, (n_out, 3, 1, 3)).astype(np.float32)
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])
    y = helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, n_out, "h", "w"])
    init = helper.make_tensor("W", TensorProto.FLOAT, list(wt.shape), wt.ravel().tolist())
    node = helper.make_node(
        "Conv", ["image", "W"], ["scores"], kernel_shape=[1, 3], pads=[0, 1, 0, 1]
    )
    graph = helper.make_graph([node], "edge", [x], [y], initializer=[init])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


@pytest.fixture
def segmenter(tmp_path):
    from semloc.segment import create_segmenter

    path = edge_model(tmp_path / "edge.onnx")
    return create_segmenter(f"onnx:{path}", SegmentOptions())


def frame_of(rgb):
    return Frame(scan="s", index=0, name="000000", rgb=rgb)


def test_flip_tta_is_the_mean_of_both_passes(segmenter):
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 256, (24, 32, 3)).astype(np.uint8)
    out_size = (32, 24)
    tta = TtaSegmenter(segmenter, TtaConfig(flip=True))
    got = tta.segment(frame_of(rgb), out_size)
    plain = segmenter.segment(frame_of(rgb), out_size)
    mirrored = segmenter.segment(frame_of(np.ascontiguousarray(rgb[:, ::-1])), out_size)[:, ::-1]
    assert np.abs(plain - mirrored).max() > 0.05  # the two passes differ
    np.testing.assert_allclose(got, (plain + mirrored) / 2, atol=1e-6)
    np.testing.assert_allclose(got.sum(axis=2), 1, atol=1e-5)


def test_scales_average_resized_passes(segmenter):
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 256, (24, 32, 3)).astype(np.uint8)
    got = TtaSegmenter(segmenter, TtaConfig(scales=(0.5, 1.0))).segment(frame_of(rgb), (16, 12))
    half = segmenter.segment(transform_frame(frame_of(rgb), 0.5, False), (16, 12))
    full = segmenter.segment(frame_of(rgb), (16, 12))
    np.testing.assert_allclose(got, (half + full) / 2, atol=1e-6)


def test_transform_frame_flips_and_resizes_every_image():
    lab = np.arange(12, dtype=np.uint8).reshape(3, 4)
    f = Frame(scan="s", index=0, name="x", rgb=np.zeros((3, 4, 3), np.uint8), labels=lab)
    g = transform_frame(f, 1.0, True)
    np.testing.assert_array_equal(g.labels, lab[:, ::-1])
    h = transform_frame(f, 2.0, False)
    assert h.rgb.shape == (6, 8, 3) and h.labels.shape == (6, 8)
    np.testing.assert_array_equal(h.labels[::2, ::2], lab)


@pytest.mark.parametrize(
    "text, flip, scales",
    [
        ("flip", True, (1.0,)),
        ("flip,scales=0.75,1.0", True, (0.75, 1.0)),
        ("scales=0.5,1,1.5", False, (0.5, 1.0, 1.5)),
        ("none", False, (1.0,)),
        (None, False, (1.0,)),
    ],
)
def test_parse_tta(text, flip, scales):
    cfg = parse_tta(text)
    assert cfg.flip == flip and cfg.scales == scales


@pytest.mark.parametrize("text", ["flop", "scales=big", "scales=0", "scales=9", "1.0,flip"])
def test_parse_tta_errors_are_one_line(text):
    with pytest.raises(InputError) as exc:
        parse_tta(text)
    assert "--tta" in str(exc.value) and "\n" not in str(exc.value)


def test_without_augmentation_the_segmenter_is_unchanged(segmenter):
    assert with_tta(segmenter, TtaConfig()) is segmenter


def test_cli_segment_with_tta(tmp_path, frames_scan, capsys, segmenter):
    from PIL import Image  # noqa: F401  (frames_scan writes PNGs)

    path = edge_model(tmp_path / "m.onnx")
    rng = np.random.default_rng(3)
    rgbs = [rng.integers(0, 256, (24, 32, 3)).astype(np.uint8) for _ in range(2)]
    scan = frames_scan(tmp_path / "s", rgbs)
    code = main(["segment", str(scan), "--model", f"onnx:{path}", "--tta", "flip", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    assert doc["tta"] == {"flip": True, "scales": [1.0]}
    code = main(["segment", str(scan), "--model", f"onnx:{path}", "--tta", "flop"])
    _, err = capsys.readouterr()
    assert code == 1 and err.count("\n") == 1 and "--tta" in err
