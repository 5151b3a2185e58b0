"""The TFLite backend on the real ADE20K DeepLabv3 MobileNetV2 model.

The model is not part of the project: it is looked up in ``$SEMLOC_MODELS`` or in
the folder tests/data_paths.py names (``ade20k-deeplabv3-mobilenetv2/model.tflite``), and these
tests skip with the reason when it is absent. The sidecar used is the one the docs ship.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_paths import MODELS, TUM
from semloc.cli.app import main
from semloc.labels import SUNRGBD37

pytest.importorskip("ai_edge_litert", reason="needs the tflite extra: pip install 'semloc[tflite]'")

REPO = Path(__file__).resolve().parents[2]
MODEL = MODELS / "ade20k-deeplabv3-mobilenetv2" / "model.tflite"
SIDECAR = REPO / "src/semloc/segment/sidecars/deeplabv3-mobilenetv2-ade20k.tflite.json"

needs_model = pytest.mark.skipif(
    not MODEL.is_file(), reason=f"ADE20K TFLite model not found at {MODEL} (set SEMLOC_MODELS)"
)


@pytest.fixture
def model(tmp_path) -> Path:
    """The real model linked into tmp_path with the documented sidecar beside it."""
    link = tmp_path / "deeplab.tflite"
    link.symlink_to(MODEL)
    (tmp_path / "deeplab.tflite.json").write_text(SIDECAR.read_text())
    return link


def indoor_image(width=640, height=480) -> np.ndarray:
    """A plain beige wall above a brown floor, with a little texture."""
    rng = np.random.default_rng(0)
    img = np.empty((height, width, 3), np.float32)
    img[: height * 6 // 10] = (205, 200, 188)
    img[height * 6 // 10 :] = (120, 85, 55)
    img += rng.normal(0, 4, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


@needs_model
@pytest.mark.slow
def test_real_model_through_the_cli(tmp_path, frames_scan, model, capsys):
    scan = frames_scan(tmp_path / "s", [indoor_image()] * 2, cloud=False)
    code = main(["segment", str(scan), "--model", f"tflite:{model}", "--json"])
    out, err = capsys.readouterr()
    assert code == 0, err
    doc = json.loads(out)
    assert doc["backend"] == "tflite" and doc["label_set"] == "ade20k150"
    assert doc["input_size"] == [513, 513] and doc["output_size"] == [160, 120]
    assert doc["segmented"] == 2 and doc["frames_per_second"] > 0
    with np.load(scan / "semantics" / "000000.npz") as npz:
        p = npz["probs"].astype(np.float32)
    assert p.shape == (120, 160, 37)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=2e-2)
    pred = p.argmax(-1)
    # the wall is recognised as wall over most of the upper part
    upper = pred[: 120 * 5 // 10]
    assert (upper == SUNRGBD37.index("wall")).mean() > 0.5
    # classes with no ADE20K counterpart receive only the spread unknown mass: equal
    spread = [SUNRGBD37.index(n) for n in ("paper", "night_stand", "shower_curtain")]
    np.testing.assert_allclose(p[..., spread[0]], p[..., spread[1]], atol=1e-3)
    np.testing.assert_allclose(p[..., spread[0]], p[..., spread[2]], atol=1e-3)
    assert (p[..., spread[0]] > 0).all()


@needs_model
def test_real_model_any_image_size_and_stretch(tmp_path, model):
    from semloc.segment import Frame, SegmentOptions, create_segmenter

    seg = create_segmenter(f"tflite:{model}", SegmentOptions(fit="stretch", threads=1))
    frame = Frame(scan="s", index=0, name="0", rgb=indoor_image(300, 200))
    p = seg.segment(frame, (75, 50))
    assert p.shape == (50, 75, 37)
    np.testing.assert_allclose(p.sum(-1), 1.0, atol=1e-4)


@needs_model
def test_input_size_the_model_cannot_take(tmp_path, frames_scan, model, capsys):
    scan = frames_scan(tmp_path / "s", [indoor_image(64, 48)], cloud=False)
    code = main(["segment", str(scan), "--model", f"tflite:{model}", "--input-size", "640x480"])
    _, err = capsys.readouterr()
    assert code == 1 and "deeplab.tflite" in err and "640x480" in err


def test_not_a_tflite_model(tmp_path, frames_scan, capsys):
    bad = tmp_path / "bad.tflite"
    bad.write_bytes(b"\x00" * 64)
    scan = frames_scan(tmp_path / "s", [indoor_image(64, 48)], cloud=False)
    code = main(["segment", str(scan), "--model", f"tflite:{bad}"])
    _, err = capsys.readouterr()
    assert code == 1 and "bad.tflite" in err and "not a TFLite model" in err
    assert len(err.strip().splitlines()) == 1


@needs_model
@pytest.mark.skipif(not TUM.is_dir(), reason=f"real TUM frames not found at {TUM}")
@pytest.mark.slow
def test_no_sidecar_gives_the_sidecars_maps_on_real_frames(tmp_path, frames_scan, capsys):
    """The shipped sidecar is found by the model's hash: the bare model file segments
    real TUM frames exactly as the model with the sidecar beside it."""
    from PIL import Image

    names = sorted((TUM / "rgb").glob("*.png"))[:2]
    rgbs = [np.asarray(Image.open(p).convert("RGB")) for p in names]
    bare = tmp_path / "bare" / "model.tflite"
    bare.parent.mkdir()
    bare.symlink_to(MODEL)
    with_sidecar = tmp_path / "side" / "model.tflite"
    with_sidecar.parent.mkdir()
    with_sidecar.symlink_to(MODEL)
    (tmp_path / "side" / "model.tflite.json").write_text(SIDECAR.read_text())
    maps = []
    for k, m in enumerate((bare, with_sidecar)):
        scan = frames_scan(tmp_path / f"s{k}", rgbs, cloud=False)
        code = main(["segment", str(scan), "--model", f"tflite:{m}", "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        doc = json.loads(out)
        assert doc["config_source"].startswith(("shipped", "sidecar")[k])
        assert "normalise" not in err
        maps.append([np.load(p)["probs"] for p in sorted((scan / "semantics").glob("*.npz"))])
    assert len(maps[0]) == 2
    for a, b in zip(*maps, strict=True):
        np.testing.assert_array_equal(a, b)
