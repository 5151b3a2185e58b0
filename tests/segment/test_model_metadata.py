"""Models that configure themselves: TFLite metadata, ONNX metadata_props, sidecars
shipped with semloc found by the model file's SHA-256, and the warning when nothing says
how to normalise the input."""

from __future__ import annotations

import hashlib
import io
import json
import logging
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest

from data_paths import ADE20K_TFLITE, TUM
from semloc.cli.app import main
from semloc.errors import FormatError
from semloc.labels import NYU40
from semloc.labels.ade20k import ADE20K150
from semloc.segment import model as model_mod
from semloc.segment.metadata import (
    label_set_for_names,
    read_onnx_metadata,
    read_tflite_metadata,
)

REPO = Path(__file__).resolve().parents[2]


# ----------------------------------------------------------------- TFLite FlatBuffers


def tflite_with_metadata(
    *,
    mean=(127.5,),
    std=(127.5,),
    size=(513, 513),
    labels: list[str] | None = None,
    corrupt_metadata: bool = False,
    base_model: bytes | None = None,
) -> bytes:
    """A TFLite Model FlatBuffer (no subgraphs: enough for the metadata reader) whose
    TFLITE_METADATA buffer holds a TFLite Support ModelMetadata, written with the
    flatbuffers builder field by field after metadata_schema.fbs; labels packed in an
    appended zip, as the metadata writer does."""
    flatbuffers = pytest.importorskip("flatbuffers", reason="needs the flatbuffers package")
    b = flatbuffers.Builder(1024)
    # NormalizationOptions {mean:[float], std:[float]}
    mean_v = b.CreateNumpyVector(np.asarray(mean, np.float32))
    std_v = b.CreateNumpyVector(np.asarray(std, np.float32))
    b.StartObject(2)
    b.PrependUOffsetTRelativeSlot(0, mean_v, 0)
    b.PrependUOffsetTRelativeSlot(1, std_v, 0)
    norm = b.EndObject()
    # ProcessUnit {options_type:ubyte = 1 (NormalizationOptions), options}
    b.StartObject(2)
    b.PrependUint8Slot(0, 1, 0)
    b.PrependUOffsetTRelativeSlot(1, norm, 0)
    pu = b.EndObject()
    # ImageSize {width, height}; ImageProperties {color_space:byte = RGB, default_size}
    b.StartObject(2)
    b.PrependUint32Slot(0, size[0], 0)
    b.PrependUint32Slot(1, size[1], 0)
    isize = b.EndObject()
    b.StartObject(2)
    b.PrependInt8Slot(0, 1, 0)
    b.PrependUOffsetTRelativeSlot(1, isize, 0)
    iprops = b.EndObject()
    # Content {content_properties_type = 2 (ImageProperties), content_properties}
    b.StartObject(3)
    b.PrependUint8Slot(0, 2, 0)
    b.PrependUOffsetTRelativeSlot(1, iprops, 0)
    content = b.EndObject()
    b.StartVector(4, 1, 4)
    b.PrependUOffsetTRelative(pu)
    pus = b.EndVector()
    # input TensorMetadata {name 0, description 1, dimension_names 2, content 3,
    # process_units 4, stats 5, associated_files 6}
    name = b.CreateString("image")
    b.StartObject(7)
    b.PrependUOffsetTRelativeSlot(0, name, 0)
    b.PrependUOffsetTRelativeSlot(3, content, 0)
    b.PrependUOffsetTRelativeSlot(4, pus, 0)
    tin = b.EndObject()
    out_files = []
    if labels is not None:
        fname = b.CreateString("labels.txt")
        # AssociatedFile {name 0, description 1, type:byte 2 = TENSOR_AXIS_LABELS}
        b.StartObject(4)
        b.PrependUOffsetTRelativeSlot(0, fname, 0)
        b.PrependInt8Slot(2, 2, 0)
        out_files.append(b.EndObject())
    b.StartVector(4, len(out_files), 4)
    for f in reversed(out_files):
        b.PrependUOffsetTRelative(f)
    files_v = b.EndVector()
    b.StartObject(7)
    b.PrependUOffsetTRelativeSlot(6, files_v, 0)
    tout = b.EndObject()
    vecs = []
    for t in (tin, tout):
        b.StartVector(4, 1, 4)
        b.PrependUOffsetTRelative(t)
        vecs.append(b.EndVector())
    # SubGraphMetadata {name 0, description 1, input_tensor_metadata 2, output 3}
    b.StartObject(9)
    b.PrependUOffsetTRelativeSlot(2, vecs[0], 0)
    b.PrependUOffsetTRelativeSlot(3, vecs[1], 0)
    sg = b.EndObject()
    b.StartVector(4, 1, 4)
    b.PrependUOffsetTRelative(sg)
    sgs = b.EndVector()
    mname = b.CreateString("test model")
    # ModelMetadata {name 0, description 1, version 2, subgraph_metadata 3}
    b.StartObject(8)
    b.PrependUOffsetTRelativeSlot(0, mname, 0)
    b.PrependUOffsetTRelativeSlot(3, sgs, 0)
    mm = b.EndObject()
    b.Finish(mm, file_identifier=b"M001")
    meta = bytes(b.Output())
    if corrupt_metadata:
        meta = meta[:12] + b"\xff" * (len(meta) - 12)
    if base_model is not None:
        return with_metadata_buffer(base_model, meta, labels)

    m = flatbuffers.Builder(1024)
    data = m.CreateNumpyVector(np.frombuffer(meta, np.uint8))
    # Buffer {data 0}; buffer 0 is the empty sentinel
    m.StartObject(3)
    empty = m.EndObject()
    m.StartObject(3)
    m.PrependUOffsetTRelativeSlot(0, data, 0)
    mbuf = m.EndObject()
    m.StartVector(4, 2, 4)
    m.PrependUOffsetTRelative(mbuf)
    m.PrependUOffsetTRelative(empty)
    bufs = m.EndVector()
    key = m.CreateString("TFLITE_METADATA")
    # Metadata {name 0, buffer:uint 1}
    m.StartObject(2)
    m.PrependUOffsetTRelativeSlot(0, key, 0)
    m.PrependUint32Slot(1, 1, 0)
    md = m.EndObject()
    m.StartVector(4, 1, 4)
    m.PrependUOffsetTRelative(md)
    mds = m.EndVector()
    # Model {version 0, operator_codes 1, subgraphs 2, description 3, buffers 4,
    # metadata_buffer 5, metadata 6}
    m.StartObject(8)
    m.PrependUint32Slot(0, 3, 0)
    m.PrependUOffsetTRelativeSlot(4, bufs, 0)
    m.PrependUOffsetTRelativeSlot(6, mds, 0)
    root = m.EndObject()
    m.Finish(root, file_identifier=b"TFL3")
    model = bytes(m.Output())
    if labels is not None:
        z = io.BytesIO()
        with zipfile.ZipFile(z, "w") as zf:
            zf.writestr("labels.txt", "\n".join(labels) + "\n")
        model += z.getvalue()
    return model


def with_metadata_buffer(model: bytes, meta: bytes, labels: list[str] | None) -> bytes:
    """A real TFLite model with a TFLITE_METADATA buffer added, without rewriting it: a new
    root Model table is put in front of the unchanged file (shifted by a multiple of 16,
    so buffer alignment holds), pointing forward into the old tables for everything but
    two vectors, buffers and metadata, each the old entries plus a new one."""
    from semloc.segment.metadata import _Fb

    fb = _Fb(model, Path("base.tflite"), "model")
    root = fb.root()

    def vec_tables(index: int) -> list[int]:
        return fb.tables(root, index)

    refs = {i: fb.table(root, i) for i in (1, 2, 3, 7)}  # opcodes, subgraphs, description, sigs
    version = fb.scalar(root, 0, "<I")
    old_buffers, old_meta = vec_tables(4), vec_tables(6)
    head = bytearray()

    def here() -> int:
        return len(head)

    def u32(v: int) -> None:
        head.extend(struct.pack("<I", v))

    def align(n: int) -> None:
        while len(head) % n:
            head.append(0)

    # plan: [root u32]["TFL3"][vtable][Model][buffers vec][metadata vec][Metadata][Buffer]
    #       [name string][data vector] ... padding ... [old model]
    fixups: list[tuple[int, str, int]] = []  # (position, kind, target) resolved at the end
    u32(0)
    head.extend(b"TFL3")
    vt = here()
    head.extend(struct.pack("<HH", 4 + 2 * 8, 4 + 4 * 7))
    head.extend(struct.pack("<8H", 4, 8, 12, 16, 20, 0, 24, 28))
    table = here()
    head[0:4] = struct.pack("<I", table)
    head.extend(struct.pack("<i", table - vt))
    u32(version)
    for i in (1, 2, 3):
        fixups.append((here(), "old", refs[i] if refs[i] is not None else -1))
        u32(0)
    buffers_field = here()
    u32(0)
    metadata_field = here()
    u32(0)
    fixups.append((here(), "old", refs[7] if refs[7] is not None else -1))
    u32(0)
    for i, slot in ((1, 1), (2, 2), (3, 3), (7, 7)):
        if refs[i] is None:  # an absent field: no vtable entry
            head[vt + 4 + 2 * slot : vt + 6 + 2 * slot] = b"\0\0"

    def set_ref(field: int, target: int) -> None:
        head[field : field + 4] = struct.pack("<I", target - field)

    align(4)
    set_ref(buffers_field, here())
    u32(len(old_buffers) + 1)
    for t in old_buffers:
        fixups.append((here(), "old", t))
        u32(0)
    buf_slot = here()
    u32(0)
    set_ref(metadata_field, here())
    u32(len(old_meta) + 1)
    for t in old_meta:
        fixups.append((here(), "old", t))
        u32(0)
    meta_slot = here()
    u32(0)
    # Metadata {name, buffer}
    mvt = here()
    head.extend(struct.pack("<HHHH", 8, 12, 4, 8))
    mtable = here()
    set_ref(meta_slot, mtable)
    head.extend(struct.pack("<i", mtable - mvt))
    name_field = here()
    u32(0)
    u32(len(old_buffers))
    # Buffer {data}
    bvt = here()
    head.extend(struct.pack("<HHH", 6, 8, 4))
    align(4)
    btable = here()
    set_ref(buf_slot, btable)
    head.extend(struct.pack("<i", btable - bvt))
    data_field = here()
    u32(0)
    set_ref(name_field, here())
    u32(len(b"TFLITE_METADATA"))
    head.extend(b"TFLITE_METADATA\0")
    align(16)
    head.extend(b"\0" * 12)
    set_ref(data_field, here())
    u32(len(meta))
    head.extend(meta)
    align(16)
    shift = len(head)
    for pos, _kind, target in fixups:
        if target >= 0:
            head[pos : pos + 4] = struct.pack("<I", shift + target - pos)
    out = bytes(head) + model
    if labels is not None:
        z = io.BytesIO()
        with zipfile.ZipFile(z, "w") as zf:
            zf.writestr("labels.txt", "\n".join(labels) + "\n")
        out += z.getvalue()
    return out


ADE_LABELS = ["background", *(n.replace("_", " ") for n in ADE20K150)]


def test_tflite_metadata_read(tmp_path):
    p = tmp_path / "m.tflite"
    p.write_bytes(tflite_with_metadata(mean=(127.5,), std=(127.5,), labels=ADE_LABELS))
    meta = read_tflite_metadata(p)
    assert meta["mean"] == [127.5] * 3 and meta["std"] == [127.5] * 3
    assert meta["input_size"] == [513, 513] and meta["channel_order"] == "rgb"
    assert meta["labels"] == ADE_LABELS
    p.write_bytes(tflite_with_metadata(mean=(123.7, 116.3, 103.5), std=(58.4, 57.1, 57.4)))
    meta = read_tflite_metadata(p)
    np.testing.assert_allclose(meta["mean"], [123.7, 116.3, 103.5], rtol=1e-6)
    np.testing.assert_allclose(meta["std"], [58.4, 57.1, 57.4], rtol=1e-6)
    assert "labels" not in meta


def test_tflite_without_metadata_and_not_tflite(tmp_path):
    p = tmp_path / "m.tflite"
    p.write_bytes(b"\x00" * 16)
    assert read_tflite_metadata(p) == {}
    real = ADE20K_TFLITE
    if real.is_file():  # the shared model carries no metadata
        assert read_tflite_metadata(real) == {}


def test_tflite_corrupt_metadata_is_a_format_error(tmp_path):
    p = tmp_path / "m.tflite"
    p.write_bytes(tflite_with_metadata(corrupt_metadata=True))
    with pytest.raises(FormatError, match=r"m\.tflite"):
        read_tflite_metadata(p)


def test_resolve_config_from_tflite_metadata(tmp_path):
    p = tmp_path / "m.tflite"
    p.write_bytes(tflite_with_metadata(labels=ADE_LABELS))
    cfg, source, normalised, err = model_mod.resolve_config(p, read_tflite_metadata)
    assert err is None and source == "metadata" and normalised
    assert cfg.label_set == "ade20k150" and cfg.input_size == (513, 513)
    assert cfg.mean == (127.5,) * 3 and cfg.std == (127.5,) * 3


def test_label_names_match_label_sets():
    from semloc.labels import NYU40, SUNRGBD37

    assert label_set_for_names(ADE_LABELS) == "ade20k150"
    assert label_set_for_names(list(SUNRGBD37)) == "sunrgbd37"
    assert label_set_for_names(["void", *NYU40]) == "nyu40"
    assert label_set_for_names(["Wall", "Floor", *SUNRGBD37[2:]]) == "sunrgbd37"
    assert label_set_for_names(["cat", "dog"]) is None
    assert label_set_for_names([*SUNRGBD37[:36], "not_a_bag"]) == "sunrgbd37"
    assert label_set_for_names([*SUNRGBD37[:30], *["x"] * 7]) is None


# ------------------------------------------------------------------------------ ONNX

onnx = pytest.importorskip("onnx", reason="the onnx package builds the test model")


def onnx_model(path: Path, props: dict[str, str] | None) -> Path:
    from test_segment_onnx import colour_weights, conv_model

    conv_model(path, 41, colour_weights(41, 1), nhwc=True, fixed=(32, 32))
    if props:
        m = onnx.load(str(path))
        onnx.helper.set_model_props(m, props)
        onnx.save(m, str(path))
    return path


def test_onnx_metadata_props_read(tmp_path):
    p = onnx_model(
        tmp_path / "m.onnx",
        {
            "mean": "0,0,0",
            "std": "[255, 255, 255]",
            "input_size": "32x32",
            "names": repr(dict(enumerate(["void", *NYU40]))),
            "author": "nobody",
        },
    )  # fmt: skip
    meta = read_onnx_metadata(p)
    assert meta["mean"] == [0, 0, 0] and meta["std"] == [255, 255, 255]
    assert meta["input_size"] == [32, 32] and len(meta["labels"]) == 41
    p2 = onnx_model(tmp_path / "s.onnx", {"semloc": json.dumps({"label_set": "nyu40", "std": 2})})
    assert read_onnx_metadata(p2) == {"label_set": "nyu40", "std": 2}
    assert read_onnx_metadata(onnx_model(tmp_path / "n.onnx", None)) == {}


def _segment(capsys, scan, model, *extra):
    code = main(["segment", str(scan), "--model", f"onnx:{model}", "--json", *extra])
    out, err = capsys.readouterr()
    return code, out, err


def _maps(scan: Path) -> list[np.ndarray]:
    out = []
    for f in sorted((scan / "semantics").glob("*.npz")):
        with np.load(f) as z:
            out.append(z["probs"].copy())
    return out


def test_onnx_metadata_gives_the_sidecars_maps(tmp_path, frames_scan, capsys):
    pytest.importorskip("onnxruntime", reason="needs the onnx extra")
    from test_segment_onnx import half_image

    sidecar = {"label_set": "nyu40", "mean": 0, "std": 255}
    for d in ("a", "b"):
        (tmp_path / d).mkdir()
    a = onnx_model(tmp_path / "a" / "m.onnx", None)
    (tmp_path / "a" / "m.onnx.json").write_text(json.dumps(sidecar))
    labels = json.dumps(["void", *NYU40])
    b = onnx_model(tmp_path / "b" / "m.onnx", {"mean": "0", "std": "255", "labels": labels})
    s1 = frames_scan(tmp_path / "s1", [half_image()])
    s2 = frames_scan(tmp_path / "s2", [half_image()])
    code, out, err = _segment(capsys, s1, a)
    assert code == 0, err
    assert json.loads(out)["config_source"].startswith("sidecar")
    code, out, err = _segment(capsys, s2, b)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["config_source"] == "metadata" and doc["label_set"] == "nyu40"
    for x, y in zip(_maps(s1), _maps(s2), strict=True):
        np.testing.assert_array_equal(x, y)


def test_warns_once_naming_the_normalisation_assumed(tmp_path, frames_scan, capsys, caplog):
    pytest.importorskip("onnxruntime", reason="needs the onnx extra")
    from test_segment_onnx import half_image

    m = onnx_model(tmp_path / "plain.onnx", {"label_set": "nyu40"})
    caplog.set_level(logging.WARNING)
    for k in range(2):
        scan = frames_scan(tmp_path / f"s{k}", [half_image()])
        code, _, err = _segment(capsys, scan, m)
        assert code == 0, err
    warned = [r.getMessage() for r in caplog.records if "normalise" in r.getMessage()]
    assert len(warned) == 1
    assert "plain.onnx" in warned[0] and "(x - 0) / 255" in warned[0] and "RGB" in warned[0]


def test_shipped_sidecar_found_by_hash(tmp_path, frames_scan, capsys, monkeypatch):
    pytest.importorskip("onnxruntime", reason="needs the onnx extra")
    from test_segment_onnx import half_image

    m = onnx_model(tmp_path / "known.onnx", None)
    digest = hashlib.sha256(m.read_bytes()).hexdigest()
    shipped = tmp_path / "shipped"
    shipped.mkdir()
    (shipped / "known.json").write_text(
        json.dumps({"sha256": [digest], "label_set": "nyu40", "mean": 0, "std": 255})
    )
    (shipped / "other.json").write_text(json.dumps({"sha256": "0" * 64, "label_set": "ade20k150"}))
    monkeypatch.setattr(model_mod, "SIDECAR_DIR", shipped)
    scan = frames_scan(tmp_path / "s", [half_image()])
    code, out, err = _segment(capsys, scan, m)
    assert code == 0, err
    doc = json.loads(out)
    assert doc["config_source"] == "shipped known.json" and doc["label_set"] == "nyu40"
    # a sidecar next to the model wins over the shipped one
    (tmp_path / "known.onnx.json").write_text(json.dumps({"label_set": "nyu40", "std": 1}))
    assert model_mod.resolve_config(m, read_onnx_metadata)[0].std == (1.0, 1.0, 1.0)


def test_the_shipped_sidecars_are_in_the_package_and_valid():
    table = model_mod.packaged_sidecars()
    deeplab = "9476784566f88bf0bdc3169f0012fb7d08857b325811d8c1aaf5ada1c0d4e4f9"
    assert table[deeplab].name == "deeplabv3-mobilenetv2-ade20k.tflite.json"
    assert table[deeplab].parent == Path(model_mod.__file__).parent / "sidecars"
    for f in set(table.values()):
        cfg = model_mod.read_sidecar(f)
        assert cfg.label_set in ("ade20k150", "nyu40", "sunrgbd37", "scannet20")


REAL = ADE20K_TFLITE


@pytest.mark.skipif(not REAL.is_file(), reason=f"ADE20K TFLite model not found at {REAL}")
@pytest.mark.skipif(not TUM.is_dir(), reason=f"real TUM frames not found at {TUM}")
@pytest.mark.slow
def test_real_model_configured_by_its_own_metadata(tmp_path, frames_scan, capsys):
    """The real DeepLab model given TFLite metadata (normalisation, size, ADE20K labels)
    and no sidecar (its hash is no longer the shipped one's) segments real frames exactly
    as the plain model with the project's sidecar."""
    pytest.importorskip("ai_edge_litert", reason="needs the tflite extra")
    from PIL import Image

    meta_model = tmp_path / "m" / "deeplab-meta.tflite"
    meta_model.parent.mkdir()
    meta_model.write_bytes(tflite_with_metadata(labels=ADE_LABELS, base_model=REAL.read_bytes()))
    meta = read_tflite_metadata(meta_model)
    assert meta["mean"] == [127.5] * 3 and meta["input_size"] == [513, 513]
    assert label_set_for_names(meta["labels"]) == "ade20k150"
    plain = tmp_path / "p" / "model.tflite"
    plain.parent.mkdir()
    plain.symlink_to(REAL)
    (tmp_path / "p" / "model.tflite.json").write_text(
        (model_mod.SIDECAR_DIR / "deeplabv3-mobilenetv2-ade20k.tflite.json").read_text()
    )
    rgb = [np.asarray(Image.open(sorted((TUM / "rgb").glob("*.png"))[10]).convert("RGB"))]
    maps = []
    for k, m in enumerate((meta_model, plain)):
        scan = frames_scan(tmp_path / f"s{k}", rgb, cloud=False)
        code = main(["segment", str(scan), "--model", f"tflite:{m}", "--json"])
        out, err = capsys.readouterr()
        assert code == 0, err
        doc = json.loads(out)
        assert doc["config_source"] == ("metadata", f"sidecar {plain}.json")[k]
        maps.append(_maps(scan))
    for a, b in zip(*maps, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_damaged_packed_label_file_is_no_crash():
    """Regression (fuzz, 1000 cases): a packed labels.txt whose local header claims a
    longer file name than it has made zipfile read past the end and raise EOFError from
    inside the metadata reader."""
    from semloc.segment.metadata import _packed_file

    z = io.BytesIO()
    with zipfile.ZipFile(z, "w") as zf:
        zf.writestr("labels.txt", "background\nwall\nbuilding\nsky\nfloor\n")
    blob = b"\x00" * 64 + z.getvalue()  # appended to a model, as in a .tflite
    assert _packed_file(blob, "labels.txt", Path("m.tflite")).startswith("background")
    damaged = bytearray(blob)
    damaged[64 + 28] = 0xFF  # the local header's extra-field length: 255 bytes
    assert _packed_file(bytes(damaged), "labels.txt", Path("m.tflite")) is None
