"""Every reader against damaged input: exit 1 with one stderr line, or exit 0 with finite
outputs; never a traceback, never a warning (docs/formats.md, "Errors").

Each test damages one input of a valid seed (fuzz_support.Seeds) and runs the command
that reads it, in-process. ``SEMLOC_FUZZ_EXAMPLES`` sets the examples per reader
(``make fuzz``: 1000; ``make test``: 40, see fuzz_support.FUZZ_EXAMPLES).
"""

from __future__ import annotations

import io
import json
import shutil
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from fuzz_mutations import mutate_bytes, mutate_json
from fuzz_support import FUZZ_EXAMPLES, SCENE, assert_contract, run_cli
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

pytestmark = pytest.mark.slow

FUZZ = settings(
    max_examples=FUZZ_EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=[
        HealthCheck.too_slow,
        HealthCheck.function_scoped_fixture,
        HealthCheck.data_too_large,
        HealthCheck.filter_too_much,
    ],
)


def _fresh(path: Path) -> Path:
    if path.exists():
        shutil.rmtree(path)
    return path


def _check_does_not_crash(scan: Path) -> None:
    """``semloc check`` lists problems (stdout) and exits 0 or 1; no traceback, no warning."""
    rc, _out, err = run_cli("check", scan)
    assert rc in (0, 1) and "Traceback" not in err and "Warning" not in err, err


# ------------------------------------------------------------------ scan folders


@FUZZ
@given(data=st.data())
def test_scan_json(seeds, data):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "scan.json").read_text())
    (scan / "scan.json").write_bytes(data.draw(mutate_json(doc)))
    (scan / "place.json").unlink()
    rc, _, err = run_cli("describe", scan)
    assert_contract(rc, err, outputs=[scan / "place.json"])
    _check_does_not_crash(scan)


@FUZZ
@given(data=st.data())
def test_cloud_ply_binary(seeds, data):
    scan = seeds.copy(seeds.labelled)
    (scan / "place.json").unlink()
    raw = (scan / "cloud.ply").read_bytes()
    (scan / "cloud.ply").write_bytes(data.draw(mutate_bytes(raw)))
    rc, _, err = run_cli("describe", scan)
    assert_contract(rc, err, outputs=[scan / "place.json"])
    _check_does_not_crash(scan)


@FUZZ
@given(data=st.data())
def test_cloud_ply_ascii(seeds, data):
    scan = seeds.copy(seeds.labelled_ascii)
    raw = (scan / "cloud.ply").read_bytes()
    (scan / "cloud.ply").write_bytes(data.draw(mutate_bytes(raw)))
    rc, _, err = run_cli("describe", scan)
    assert_contract(rc, err, outputs=[scan / "place.json"])
    _check_does_not_crash(scan)


@FUZZ
@given(data=st.data())
def test_place_json(seeds, data):
    scan = seeds.copy(seeds.labelled)
    doc = json.loads((scan / "place.json").read_text())
    (scan / "place.json").write_bytes(data.draw(mutate_json(doc)))
    db = seeds.work / "places.db"
    db.unlink(missing_ok=True)
    rc, _, err = run_cli("db", "add", db, scan)
    assert_contract(rc, err)
    if rc == 1:
        assert not db.exists()  # nothing half-written
    _check_does_not_crash(scan)


# ------------------------------------------------------------------- fusion inputs


@FUZZ
@given(data=st.data())
def test_poses_txt(seeds, data):
    scan = seeds.copy(seeds.fuse)
    raw = (scan / "poses.txt").read_bytes()
    (scan / "poses.txt").write_bytes(data.draw(mutate_bytes(raw)))
    rc, _, err = run_cli("fuse", scan)
    assert_contract(rc, err, outputs=[scan / "fused.ply", scan / "fused_probs.npy"])
    _check_does_not_crash(scan)


def _hostile_array(draw) -> object:
    kind = draw(st.sampled_from(["shape", "values", "dtype", "key", "object"]))
    if kind == "shape":
        shape = draw(
            st.sampled_from(
                [
                    (0, 0, 37),
                    (6, 8, 0),
                    (6, 8),
                    (6, 8, 36),
                    (6, 8, 38),
                    (1, 1, 37),
                    (0, 8, 37),
                    (6, 8, 37, 1),
                    (3, 4, 37),
                ]
            )
        )
        return np.full(shape, 1 / 37, np.float16)
    if kind == "values":
        a = np.full((6, 8, 37), 1 / 37, np.float32)
        a.flat[draw(st.integers(0, a.size - 1))] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 1e38, 0.0, 1e-45, 65504.0])
        )
        if draw(st.booleans()):
            a[:] = 0.0
        return a
    if kind == "dtype":
        dtype = draw(st.sampled_from(["u1", "i8", "bool", "c8", "f8", "<U2", "V4"]))
        return np.ones((6, 8, 37)).astype(dtype)
    if kind == "key":
        return {"other": np.ones((6, 8, 37), np.float16)}
    return np.array([{"a": 1}], dtype=object)


@FUZZ
@given(data=st.data())
def test_semantics_npz(seeds, data):
    scan = seeds.copy(seeds.fuse)
    path = scan / "semantics" / "000001.npz"
    if data.draw(st.booleans()):
        path.write_bytes(data.draw(mutate_bytes(path.read_bytes(), numbers=False)))
    else:
        a = _hostile_array(data.draw)
        buf = io.BytesIO()
        if isinstance(a, dict):
            np.savez(buf, **a)
        elif a.dtype == object:
            np.savez(buf, probs=a)  # pickled: refused by the reader (allow_pickle=False)
        else:
            np.savez(buf, probs=a)
        path.write_bytes(buf.getvalue())
    rc, _, err = run_cli("fuse", scan)
    assert_contract(rc, err, outputs=[scan / "fused.ply", scan / "fused_probs.npy"])


def _png_with_size(raw: bytes, width: int, height: int) -> bytes:
    """``raw`` (a PNG) with IHDR's width and height replaced, CRC fixed."""
    assert raw[12:16] == b"IHDR"
    ihdr = struct.pack(">II", width, height) + raw[24:29]
    chunk = b"IHDR" + ihdr
    return raw[:8] + struct.pack(">I", 13) + chunk + struct.pack(">I", zlib.crc32(chunk)) + raw[33:]


@st.composite
def mutate_png(draw, raw: bytes) -> bytes:
    if draw(st.integers(0, 3)) == 0:
        sizes = [0, 1, 7, 9, 65535, 100_000, 2**31 - 1, 2**32 - 1]
        return _png_with_size(raw, draw(st.sampled_from(sizes)), draw(st.sampled_from(sizes)))
    return draw(mutate_bytes(raw, numbers=False))


@FUZZ
@given(data=st.data())
def test_depth_png(seeds, data):
    scan = seeds.copy(seeds.fuse)
    path = scan / "depth" / "000000.png"
    path.write_bytes(data.draw(mutate_png(path.read_bytes())))
    rc, _, err = run_cli("fuse", scan)
    assert_contract(rc, err, outputs=[scan / "fused.ply", scan / "fused_probs.npy"])
    _check_does_not_crash(scan)


@FUZZ
@given(data=st.data())
def test_label_png(seeds, data):
    from PIL import Image

    scan = seeds.copy(seeds.segment)
    sub = data.draw(st.sampled_from(["labels", "instances"]))
    path = scan / sub / "000001.png"
    if data.draw(st.integers(0, 4)) == 0:
        kind = data.draw(st.sampled_from(["rgb", "u16", "big-id", "size"]))
        if kind == "rgb":
            Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(path)
        elif kind == "u16":
            Image.fromarray(np.full((6, 8), 60000, np.uint16)).save(path)
        elif kind == "big-id":
            Image.fromarray(np.full((6, 8), 255, np.uint8)).save(path)
        else:
            Image.fromarray(np.ones((3, 5), np.uint8)).save(path)
    else:
        path.write_bytes(data.draw(mutate_png(path.read_bytes())))
    rc, _, err = run_cli("segment", scan, "--model", "sim")
    assert_contract(rc, err, outputs=sorted((scan / "semantics").glob("*.npz")))


@FUZZ
@given(data=st.data())
def test_model_sidecar(seeds, data):
    pytest.importorskip("onnx", reason="building the test model needs onnx (dev extra)")
    pytest.importorskip("onnxruntime", reason="semloc[onnx] not installed")
    model = seeds.onnx_model()
    sidecar = Path(f"{model}.json")
    good = json.loads(sidecar.read_text())
    scan = seeds.copy(seeds.segment)
    try:
        sidecar.write_bytes(data.draw(mutate_json(good)))
        rc, _, err = run_cli("segment", scan, "--model", f"onnx:{model}")
    finally:
        sidecar.write_text(json.dumps(good))
    assert_contract(rc, err, outputs=sorted((scan / "semantics").glob("*.npz")))


# ---------------------------------------------------------------------- importers


@FUZZ
@given(data=st.data())
def test_tum_text_files(seeds, data):
    src = seeds.copy(seeds.tum)
    name = data.draw(st.sampled_from(["rgb.txt", "depth.txt", "groundtruth.txt"]))
    (src / name).write_bytes(data.draw(mutate_bytes((src / name).read_bytes())))
    out = _fresh(seeds.work / "tum-out")
    rc, _, err = run_cli("import", "tum", src, out)
    assert_contract(rc, err, outputs=[out / "cloud.ply", out / "poses.txt", out / "scan.json"])
    if rc == 1:
        assert not out.exists()


@FUZZ
@given(data=st.data())
def test_tum_rgb_png(seeds, data):
    src = seeds.copy(seeds.tum)
    path = src / "rgb" / "1.100000.png"
    path.write_bytes(data.draw(mutate_png(path.read_bytes())))
    out = _fresh(seeds.work / "tum-out")
    rc, _, err = run_cli("import", "tum", src, out)
    assert_contract(rc, err, outputs=[out / "cloud.ply", out / "poses.txt"])


@FUZZ
@given(data=st.data())
def test_scannet_text_files(seeds, data):
    src = seeds.copy(seeds.scannet)
    name = data.draw(
        st.sampled_from(
            [
                f"{SCENE}.txt",
                "intrinsic/intrinsic_color.txt",
                "intrinsic/intrinsic_depth.txt",
                "pose/0.txt",
                "pose/1.txt",
            ]
        )
    )
    (src / name).write_bytes(data.draw(mutate_bytes((src / name).read_bytes())))
    out = _fresh(seeds.work / "scannet-out")
    rc, _, err = run_cli("import", "scannet", src, out)
    assert_contract(rc, err, outputs=[out / "cloud.ply", out / "poses.txt", out / "scan.json"])
    if rc == 1:
        assert not out.exists()
