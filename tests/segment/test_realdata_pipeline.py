"""Real TUM RGB-D frames end to end: import tum -> segment (the real ADE20K TFLite model,
configured by its shipped sidecar) -> fuse -> describe. Slow; skipped when the shared
data, the model or the tflite extra is absent."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_paths import MODELS, TUM
from semloc.cli.app import main
from semloc.io.ply import read_ply
from semloc.labels import SUNRGBD37

REPO = Path(__file__).resolve().parents[2]
MODEL = MODELS / "ade20k-deeplabv3-mobilenetv2" / "model.tflite"

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not TUM.is_dir(), reason=f"real TUM sample not found at {TUM}"),
    pytest.mark.skipif(not MODEL.is_file(), reason=f"ADE20K TFLite model not found at {MODEL}"),
]


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    assert code == 0, err
    return json.loads(out) if out.strip().startswith("{") else out


def test_real_frames_segment_fuse_describe(tmp_path, capsys):
    pytest.importorskip("ai_edge_litert", reason="needs the tflite extra")
    model = tmp_path / "model" / "deeplab.tflite"
    model.parent.mkdir()
    model.symlink_to(MODEL)  # no sidecar: the shipped one is found by the file's hash
    scan = tmp_path / "fr1-rpy"
    doc = _run(capsys, "import", "tum", TUM, scan, "--stride", "30", "--voxel", "0.03",
               "--intrinsics", "517.3,516.5,318.6,255.3", "--json")  # fmt: skip
    assert doc["frames"] == 3
    seg = _run(capsys, "segment", scan, "--model", f"tflite:{model}", "--json")
    assert seg["segmented"] == 3 and seg["config_source"].startswith("shipped")
    assert seg["label_set"] == "ade20k150"
    fused = _run(capsys, "fuse", scan, "--json")
    assert isinstance(fused, dict)
    cloud = read_ply(scan / "fused.ply", require=("label",))
    labels = cloud.properties["label"]
    assert len(labels) == doc["points"]
    seen = np.bincount(labels, minlength=len(SUNRGBD37) + 1)
    # an office: most of what the camera sees in these frames is labelled, with walls,
    # floor or furniture among the three most frequent classes
    assert seen[1:].sum() > 0.5 * len(labels)
    top = {SUNRGBD37[i - 1] for i in np.argsort(seen[1:])[::-1][:3] + 1}
    assert top & {"wall", "floor", "desk", "table", "chair", "cabinet", "ceiling"}
    _run(capsys, "describe", scan)
    place = json.loads((scan / "place.json").read_text())
    assert place["format"].startswith("semloc-place")
    assert sum(place["bosw"]) > 0
    # matched against itself in a database, the real scan is accepted: its segmentation
    # stands many of its own wall points on its own floor (about 12% here), so the
    # wall-through-floor test does not trust its floor and contradicts nothing
    db = tmp_path / "db.sqlite"
    _run(capsys, "db", "add", db, scan)
    doc = _run(capsys, "db", "query", db, scan, "--json")
    assert doc["accepted"] and doc["match_scan"] == "fr1-rpy"
    assert doc["refinement"]["walls"] == 0.0
