"""Fuzzing the readers of `import rtabmap`, `import rtabmap-db`, `import rosbag` and the
model metadata readers: on any input, exit 0, or exit 1 with exactly one line on stderr
and no traceback (hypothesis; ``SEMLOC_FUZZ_EXAMPLES`` cases per reader, 40 under `make
test` and 1,000 under `make fuzz`; slow)."""

from __future__ import annotations

import contextlib
import io
import shutil
import sqlite3
import sys
import tempfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from PIL import Image

from semloc.cli.app import main
from semloc.errors import FormatError

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "importers"))  # the database builder of those tests
sys.path.insert(0, str(HERE))
from fuzz_support import FUZZ_EXAMPLES  # noqa: E402

pytestmark = pytest.mark.slow
CASES = settings(
    max_examples=FUZZ_EXAMPLES,  # 40 under `make test`, 1000 under `make fuzz`
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
    database=None,
)


def case_dir(factory, kind: str) -> Path:
    """A fresh folder for one fuzz case (removed by the case when it passes)."""
    return Path(tempfile.mkdtemp(prefix=f"case-{kind}-", dir=factory.getbasetemp()))


def run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    out = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
        try:
            rc = main(argv)
        except SystemExit as exc:  # pragma: no cover - main returns codes
            rc = exc.code if isinstance(exc.code, int) else 1
    return rc, err.getvalue()


def check(rc: int, err: str, out_dir: Path) -> None:
    assert "Traceback" not in err, err
    if rc == 0:
        return
    lines = err.strip().splitlines()
    assert rc == 1 and len(lines) == 1, err
    assert not out_dir.exists() or not any(out_dir.iterdir())


def mutate(data: bytes, edits: list[tuple[int, int]], cut: int | None) -> bytes:
    b = bytearray(data)
    for pos, val in edits:
        if b:
            b[pos % len(b)] = val
    if cut is not None and b:
        b = b[: cut % (len(b) + 1)]
    return bytes(b)


EDITS = st.lists(st.tuples(st.integers(0, 1 << 20), st.integers(0, 255)), max_size=12)
CUT = st.none() | st.integers(0, 1 << 20)

# ------------------------------------------------------------------------ rtabmap export

POSE_LINE = "1.0 0.0 0.0 0.5 0.0 1.0 0.0 0.0 0.0 0.0 1.0 0.0"
TUM_LINE = "17.0 0.1 0.2 0.3 0.0 0.0 0.0 1.0 17"
CALIB = (
    "%YAML:1.0\n---\nimage_width: 8\nimage_height: 6\ncamera_matrix:\n   rows: 3\n"
    "   cols: 3\n   data: [ 5., 0., 3.5, 0., 5., 2.5, 0., 0., 1. ]\nlocal_transform:\n"
    "   rows: 3\n   cols: 4\n   data: [ 0., 0., 1., 0., -1., 0., 0., 0., 0., -1., 0., 0.4 ]\n"
)
TOKENS = st.sampled_from(
    ["1.0", "0.0", "-1", "nan", "inf", "1e308", "17", "154", "#", "x", "", " ", "\t", "é",
     "0.5", "1e-9", "2", "[", "]", ",", ":", "data:", "camera_matrix:", "local_transform:"]
)  # fmt: skip


@st.composite
def text_file(draw, base: str) -> bytes:
    kind = draw(st.integers(0, 3))
    if kind == 0:
        lines = base.splitlines()
        for _ in range(draw(st.integers(1, 4))):
            if not lines:
                break
            i = draw(st.integers(0, len(lines) - 1))
            words = lines[i].split(" ")
            j = draw(st.integers(0, len(words)))
            words.insert(j, draw(TOKENS))
            if draw(st.booleans()) and len(words) > 1:
                words.pop(draw(st.integers(0, len(words) - 1)))
            lines[i] = " ".join(words)
        return ("\n".join(lines) + "\n").encode()
    if kind == 1:
        return " ".join(draw(st.lists(TOKENS, max_size=40))).encode()
    if kind == 2:
        return mutate(base.encode(), draw(EDITS), draw(CUT))
    return draw(st.binary(max_size=200))


@pytest.fixture(scope="module")
def rtab_export(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("rtab") / "export"
    for d in ("rgb", "depth", "calib"):
        (src / d).mkdir(parents=True)
    for n in (17, 154):
        Image.fromarray(np.full((6, 8, 3), n, np.uint8)).save(src / "rgb" / f"{n}.png")
        Image.fromarray(np.full((6, 8), 1000 + n, np.uint16)).save(src / "depth" / f"{n}.png")
        (src / "calib" / f"{n}.yaml").write_text(CALIB)
    return src


@CASES
@given(
    poses=st.one_of(
        text_file(POSE_LINE + "\n" + POSE_LINE + "\n"),
        text_file("#timestamp x y z qx qy qz qw id\n" + TUM_LINE + "\n" + TUM_LINE[:-2] + "154\n"),
    ),
    calib=st.none() | text_file(CALIB),
    frame=st.sampled_from(["camera", "base"]),
)
def test_fuzz_import_rtabmap(rtab_export, tmp_path_factory, poses, calib, frame):
    work = case_dir(tmp_path_factory, "rt")
    src = work / "src"
    src.mkdir(parents=True)
    for d in ("rgb", "depth"):
        (src / d).symlink_to(rtab_export / d)
    (src / "calib").mkdir()
    for n in (17, 154):
        (src / "calib" / f"{n}.yaml").write_bytes(
            calib if calib is not None and n == 154 else CALIB.encode()
        )
    (src / "poses.txt").write_bytes(poses)
    out = work / "out"
    rc, err = run_cli(["import", "rtabmap", str(src), str(out), "--pose-frame", frame])
    check(rc, err, out)
    shutil.rmtree(work, ignore_errors=True)


# --------------------------------------------------------------------------- rtabmap-db


@pytest.fixture(scope="module")
def rtab_dbs(tmp_path_factory) -> dict[str, Path]:
    from rtabmap_db_builder import build

    root = tmp_path_factory.mktemp("db")
    out = {}
    for version, codec in (("0.20.16", "rvl"), ("0.17.0", "png"), ("0.11.0", "png")):
        p = root / f"{version}.db"
        build(p, version, depth_codec=codec, ids=(1, 2))
        out[version] = p
    return out


BLOB = st.one_of(
    st.binary(max_size=120),
    st.sampled_from([b"DEPTHRVL", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n"]).flatmap(
        lambda head: st.binary(max_size=80).map(lambda tail: head + tail)
    ),
)
COLUMN = st.sampled_from(
    [("Data", "image"), ("Data", "depth"), ("Data", "calibration"), ("Node", "pose"),
     ("Node", "stamp"), ("Node", "id"), ("Admin", "opt_ids"), ("Admin", "opt_poses"),
     ("Admin", "version"), ("Link", "transform"), ("Link", "type")]
)  # fmt: skip


@CASES
@given(
    version=st.sampled_from(["0.20.16", "0.17.0", "0.11.0"]),
    how=st.sampled_from(["value", "bytes"]),
    column=COLUMN,
    value=st.one_of(BLOB, st.integers(-(2**40), 2**40), st.text(max_size=12), st.none()),
    edits=EDITS,
    cut=CUT,
)
def test_fuzz_import_rtabmap_db(
    rtab_dbs, tmp_path_factory, version, how, column, value, edits, cut
):
    work = case_dir(tmp_path_factory, "db")
    db = work / "rtabmap.db"
    shutil.copyfile(rtab_dbs[version], db)
    if how == "value":
        con = sqlite3.connect(db)
        table, col = column
        try:
            con.execute(f"UPDATE {table} SET {col} = ?", (value,))
            con.commit()
        except sqlite3.Error:
            pass
        con.close()
    else:
        db.write_bytes(mutate(db.read_bytes(), edits, cut))
    out = work / "out"
    rc, err = run_cli(["import", "rtabmap-db", str(db), str(out), "--links"])
    check(rc, err, out)
    shutil.rmtree(work, ignore_errors=True)


# ------------------------------------------------------------------------------- rosbag


@pytest.fixture(scope="module")
def bags(tmp_path_factory) -> dict[str, Path]:
    pytest.importorskip("rosbags", reason="needs the rosbag extra")
    from test_import_rosbag import write_bag

    root = tmp_path_factory.mktemp("bags")
    return {
        "ros1": write_bag(root / "a.bag", "ros1", n=2),
        "mcap": write_bag(root / "b_mcap", "mcap", n=2, compressed=True),
        "sqlite3": write_bag(root / "c_sqlite", "sqlite3", n=2, depth_float=True),
    }


def _bag_file(bag: Path) -> Path:
    if bag.is_file():
        return bag
    return next(p for p in sorted(bag.iterdir()) if p.suffix in (".mcap", ".db3"))


@CASES
@given(
    kind=st.sampled_from(["ros1", "mcap", "sqlite3"]),
    edits=EDITS,
    cut=CUT,
    listing=st.booleans(),
)
def test_fuzz_import_rosbag(bags, tmp_path_factory, kind, edits, cut, listing):
    work = case_dir(tmp_path_factory, "bag")
    src = bags[kind]
    if src.is_dir():
        shutil.copytree(src, work / src.name)
        bag = work / src.name
    else:
        bag = work / src.name
        shutil.copyfile(src, bag)
    f = _bag_file(bag)
    f.write_bytes(mutate(f.read_bytes(), edits, cut))
    out = work / "out"
    argv = ["import", "rosbag", str(bag)]
    if not listing:
        argv += [str(out), "--rgb", "/cam/rgb", "--depth", "/cam/depth",
                 "--camera-info", "/cam/info", "--odom", "/odom"]  # fmt: skip
    rc, err = run_cli(argv)
    check(rc, err, out)
    shutil.rmtree(work, ignore_errors=True)


# ---------------------------------------------------------------------- model metadata


@pytest.fixture(scope="module")
def model_files(tmp_path_factory) -> dict[str, bytes]:
    sys.path.insert(0, str(HERE.parent / "segment"))
    out = {}
    try:
        from test_model_metadata import ADE_LABELS, tflite_with_metadata

        out["tflite"] = tflite_with_metadata(labels=ADE_LABELS[:5])
    except pytest.skip.Exception:
        pass
    try:
        from test_model_metadata import onnx_model

        p = tmp_path_factory.mktemp("onnx") / "m.onnx"
        onnx_model(p, {"mean": "0", "std": "255", "labels": '["void", "wall"]'})
        out["onnx"] = p.read_bytes()
    except (ImportError, pytest.skip.Exception):
        pass
    if not out:
        pytest.skip("neither flatbuffers nor onnx is installed")
    return out


@CASES
@given(kind=st.sampled_from(["tflite", "onnx"]), edits=EDITS, cut=CUT)
def test_fuzz_model_metadata_readers(model_files, tmp_path_factory, kind, edits, cut):
    from semloc.segment.metadata import read_onnx_metadata, read_tflite_metadata

    if kind not in model_files:
        return
    p = case_dir(tmp_path_factory, "meta") / f"m.{kind}"
    p.write_bytes(mutate(model_files[kind], edits, cut))
    reader = read_tflite_metadata if kind == "tflite" else read_onnx_metadata
    try:
        meta = reader(p)
    except FormatError as exc:
        assert p.name in str(exc) and "\n" not in str(exc)
    else:
        assert isinstance(meta, dict)
    shutil.rmtree(p.parent, ignore_errors=True)


# ------------------------------------------------------------------------------- 3RScan


@pytest.fixture(scope="module")
def rscan_scan(tmp_path_factory) -> tuple[Path, bytes]:
    """(a 3RScan scan folder of 3 frames, the 3RScan.json that lists it as a rescan)."""
    import json

    from test_import_3rscan import REF, SCAN, make_scan

    src, _ = make_scan(tmp_path_factory.mktemp("rscan"))
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 0.0]
    meta = [{"reference": REF, "scans": [{"reference": SCAN, "transform": T.ravel("F").tolist()}]}]
    return src, json.dumps(meta).encode()


@CASES
@given(
    target=st.sampled_from(["_info.txt", "frame-000001.pose.txt", "3RScan.json"]),
    data=st.data(),
)
def test_fuzz_import_3rscan(rscan_scan, tmp_path_factory, target, data):
    """The 3RScan readers: sequence/_info.txt, a frame's pose file, the 3RScan.json index."""
    import json

    from fuzz_mutations import mutate_bytes, mutate_json

    seed, meta = rscan_scan
    work = case_dir(tmp_path_factory, "rscan")
    src = work / seed.name
    shutil.copytree(seed, src)
    (work / "3RScan.json").write_bytes(meta)
    if target == "3RScan.json":
        (work / target).write_bytes(data.draw(mutate_json(json.loads(meta))))
    else:
        path = src / "sequence" / target
        path.write_bytes(data.draw(mutate_bytes(path.read_bytes())))
    out = work / "out"
    rc, err = run_cli(["import", "3rscan", str(src), str(out), "--meta", str(work / "3RScan.json")])
    check(rc, err, out)
    if rc == 0:
        from fuzz_support import assert_finite_file

        for name in ("scan.json", "poses.txt", "cloud.ply"):
            assert_finite_file(out / name)
    shutil.rmtree(work, ignore_errors=True)
