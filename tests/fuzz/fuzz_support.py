"""Seeds for the hostile-input tests (tests/fuzz): the smallest valid input of every
reader, a runner that calls the CLI in-process, and the error contract every run keeps.

The contract (docs/formats.md, "Errors"): a run on bad input ends with exit status 1 and
exactly one line on stderr (``semloc: error: <file>: <problem>``), no traceback and no
warning before it; a run that succeeds (exit 0) writes only finite numbers.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import math
import os
import shutil
import warnings
from pathlib import Path

import numpy as np
from PIL import Image

from semloc.cli.app import main
from semloc.io.atomic import write_json
from semloc.io.ply import write_ply

#: examples per reader. A case runs one command in-process, about 0.1 s on the shared
#: 2-core machine, so `make test` runs 40 per reader (about a minute for the 12 readers)
#: and `make fuzz` 1000 (SEMLOC_FUZZ_EXAMPLES)
FUZZ_EXAMPLES = int(os.environ.get("SEMLOC_FUZZ_EXAMPLES", "40"))

W, H, F = 8, 6, 6.0
INTR = {"width": W, "height": H, "fx": F, "fy": F, "cx": (W - 1) / 2, "cy": (H - 1) / 2}


# ------------------------------------------------------------------- the contract


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


#: warning classes Python hides by default (outside __main__): a user never sees them
_HIDDEN = (ResourceWarning, DeprecationWarning, PendingDeprecationWarning, ImportWarning)


def _shown(category: type[Warning]) -> bool:
    return not issubclass(category, _HIDDEN)


def run_cli(*argv) -> tuple[int, str, str]:
    """Run ``semloc ARGV`` in this process; (exit status, stdout, stderr).

    Warnings (numpy RuntimeWarning, Pillow's DecompressionBombWarning, ...) and log
    records of level WARNING and above are added to stderr as the console would show
    them, so the contract sees every line a user would. An exception that is not a
    SemlocError propagates (a traceback for the user: the test fails).
    """
    out, err = io.StringIO(), io.StringIO()
    handler = _Records()
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        with (
            warnings.catch_warnings(record=True) as caught,
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
        ):
            warnings.simplefilter("always")
            rc = main([str(a) for a in argv])
    finally:
        root.removeHandler(handler)
    extra = [f"{w.category.__name__}: {w.message}" for w in caught if _shown(w.category)]
    extra += [f"{r.levelname}: {r.getMessage()}" for r in handler.records]
    text = err.getvalue()
    if extra:
        text = "\n".join(extra) + "\n" + text
    return rc, out.getvalue(), text


def assert_contract(rc: int, err: str, *, outputs=()) -> None:
    """Exit 1 with one error line (no traceback, no warning), or exit 0 with no Python
    warning and finite ``outputs`` (paths of .json, .ply, .npy, .npz or poses .txt
    files written)."""
    assert "Traceback" not in err, err
    if rc == 1:
        lines = err.strip().splitlines()
        assert len(lines) == 1, f"expected one stderr line, found {len(lines)}:\n{err}"
        assert lines[0].startswith("semloc: error: "), lines[0]
        return
    assert rc == 0, f"exit status {rc}: {err}"
    # on success semloc's own logged warnings may stand (a sidecar that says nothing of
    # the normalisation: "assuming ..."); a Python warning (numpy, PIL) may not
    noise = [s for s in err.splitlines() if "Warning" in s]
    assert not noise, err
    for path in outputs:
        assert_finite_file(Path(path))


def _finite_json(doc, where: str = "") -> None:
    if isinstance(doc, float):
        assert math.isfinite(doc), f"non-finite number at {where}"
    elif isinstance(doc, dict):
        for k, v in doc.items():
            _finite_json(v, f"{where}.{k}")
    elif isinstance(doc, list):
        for k, v in enumerate(doc):
            _finite_json(v, f"{where}[{k}]")


def assert_finite_file(path: Path) -> None:
    """Every number in a file semloc wrote is finite (JSON, PLY, npy/npz, TUM poses)."""
    if not path.exists():
        return
    if path.suffix == ".json":
        _finite_json(json.loads(path.read_text()), path.name)
    elif path.suffix == ".ply":
        from semloc.io.ply import read_ply

        cloud = read_ply(path)  # rejects non-finite and absurd coordinates itself
        for name, a in cloud.properties.items():
            if a.dtype.kind == "f":
                assert np.isfinite(a).all(), f"{path}: {name} not finite"
    elif path.suffix == ".npy":
        assert np.isfinite(np.load(path).astype(np.float64)).all(), path
    elif path.suffix == ".npz":
        with np.load(path) as npz:
            for k in npz.files:
                assert np.isfinite(npz[k].astype(np.float64)).all(), f"{path}: {k}"
    elif path.suffix == ".txt":
        from semloc.io.poses import read_tum

        read_tum(path)  # finite, within range, unit quaternions


# ---------------------------------------------------------------------- the seeds


def _labelled_cloud() -> tuple[np.ndarray, np.ndarray]:
    """About 600 points: a floor (2), a table (7) and a chair (5) on it."""
    g = np.arange(0, 1.0, 0.05)
    fx, fy = np.meshgrid(g * 2, g * 2)
    floor = np.column_stack([fx.ravel(), fy.ravel(), np.zeros(fx.size)])
    a, b = np.meshgrid(np.arange(0, 0.5, 0.04), np.arange(0, 0.4, 0.04))
    table = np.column_stack([a.ravel() + 0.2, b.ravel() + 0.2, np.full(a.size, 0.7)])
    chair = np.column_stack([a.ravel() * 0.8 + 1.2, np.full(a.size, 1.3), b.ravel() + 0.1])
    pts = np.vstack([floor, table, chair])
    labels = np.concatenate(
        [np.full(len(floor), 2), np.full(len(table), 7), np.full(len(chair), 5)]
    ).astype(np.int32)
    return pts, labels


def make_labelled_scan(folder: Path, *, binary: bool = True, place: bool = False) -> Path:
    """scan.json + cloud.ply with labels (binary or ascii PLY); with ``place`` also the
    place.json that ``describe`` writes."""
    folder.mkdir(parents=True, exist_ok=True)
    pts, labels = _labelled_cloud()
    colors = np.tile(np.array([[120, 80, 40]], np.uint8), (len(pts), 1))
    write_json(
        folder / "scan.json",
        {
            "format": "semloc-scan/1",
            "name": folder.name,
            "place": "p",
            "condition": "dim",
            "label_set": "sunrgbd37",
            "up": [0, 0, 1],
        },
    )
    write_ply(folder / "cloud.ply", pts, colors, {"label": labels}, binary=binary)
    if place:
        rc, _, err = run_cli("describe", folder)
        assert rc == 0, err
    return folder


def make_fuse_scan(folder: Path, frames: int = 2) -> Path:
    """A cloud on the z = 2 plane seen by ``frames`` identity cameras, with
    semantics/*.npz (float16, (H, W, 37)), depth/*.png (16-bit mm) and poses.txt."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json(
        folder / "scan.json",
        {
            "format": "semloc-scan/1",
            "name": folder.name,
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
    write_ply(folder / "cloud.ply", pts, np.full((len(pts), 3), 128, np.uint8))
    (folder / "semantics").mkdir(exist_ok=True)
    (folder / "depth").mkdir(exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    rng = np.random.default_rng(0)
    for i in range(frames):
        p = rng.dirichlet(np.ones(37), size=(H, W)).astype(np.float16)
        np.savez_compressed(folder / "semantics" / f"{i:06d}.npz", probs=p)
        Image.fromarray(np.full((H, W), 2000, np.uint16)).save(folder / "depth" / f"{i:06d}.png")
        lines.append(f"{i}.0 0 0 0.01 0 0 0 1")
    (folder / "poses.txt").write_text("\n".join(lines) + "\n")
    return folder


def make_sim_segment_scan(folder: Path, frames: int = 2) -> Path:
    """rgb/, labels/ (8-bit ids) and instances/ (16-bit) PNGs, poses.txt, scan.json."""
    folder.mkdir(parents=True, exist_ok=True)
    write_json(
        folder / "scan.json",
        {
            "format": "semloc-scan/1",
            "name": folder.name,
            "label_set": "sunrgbd37",
            "intrinsics": INTR,
            "depth_scale": 1000.0,
        },
    )
    for sub in ("rgb", "labels", "instances"):
        (folder / sub).mkdir(exist_ok=True)
    lines = ["# timestamp tx ty tz qx qy qz qw"]
    for i in range(frames):
        lab = np.full((H, W), 1, np.uint8)
        lab[H // 2 :] = 2
        lab[1:3, 2:5] = 5
        inst = np.zeros((H, W), np.uint16)
        inst[1:3, 2:5] = 1
        rgb = np.full((H, W, 3), 40 * i, np.uint8)
        Image.fromarray(rgb).save(folder / "rgb" / f"{i:06d}.png")
        Image.fromarray(lab).save(folder / "labels" / f"{i:06d}.png")
        Image.fromarray(inst).save(folder / "instances" / f"{i:06d}.png")
        lines.append(f"{i}.0 0 0 0 0 0 0 1")
    (folder / "poses.txt").write_text("\n".join(lines) + "\n")
    return folder


def make_onnx_model(path: Path) -> Path:
    """A 1x1-convolution model: 37 sunrgbd37 logits per pixel (dynamic size), with a
    sidecar ``PATH.json`` that configures it."""
    import onnx
    from onnx import TensorProto, helper

    n_out = 37
    weight = np.zeros((n_out, 3), np.float32)
    weight[4, 0] = weight[6, 2] = 0.05
    x = helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 3, "h", "w"])
    y = helper.make_tensor_value_info("scores", TensorProto.FLOAT, [1, n_out, "h", "w"])
    wt = helper.make_tensor("W", TensorProto.FLOAT, [n_out, 3, 1, 1], weight.ravel().tolist())
    node = helper.make_node("Conv", ["image", "W"], ["scores"], kernel_shape=[1, 1])
    graph = helper.make_graph([node], "conv1x1", [x], [y], initializer=[wt])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)])
    model.ir_version = 8
    onnx.save(model, str(path))
    write_json(
        Path(f"{path}.json"),
        {
            "label_set": "sunrgbd37",
            "input_size": [8, 6],
            "channel_order": "rgb",
            "mean": [127.5, 127.5, 127.5],
            "std": [127.5, 127.5, 127.5],
            "layout": "nchw",
            "outputs": "logits",
            "fit": "letterbox",
            "temperature": 1.0,
        },
    )
    return path


def _quat_y(a: float) -> list[float]:
    return [0.0, math.sin(a / 2), 0.0, math.cos(a / 2)]


def make_tum(src: Path) -> Path:
    """A TUM RGB-D sequence: rgb.txt, depth.txt, groundtruth.txt and 3 frames of 8x6."""
    (src / "rgb").mkdir(parents=True)
    (src / "depth").mkdir()
    rgb_lines = ["# color images", "# timestamp filename"]
    depth_lines = ["# depth maps", "# timestamp filename"]
    for k, ts in enumerate([1.0, 1.1, 1.2]):
        Image.fromarray(np.full((H, W, 3), (10 * k, 100, 200), np.uint8)).save(
            src / "rgb" / f"{ts:.6f}.png"
        )
        Image.fromarray(np.full((H, W), 10000, np.uint16)).save(src / "depth" / f"{ts:.6f}.png")
        rgb_lines.append(f"{ts:.6f} rgb/{ts:.6f}.png")
        depth_lines.append(f"{ts + 0.004:.6f} depth/{ts:.6f}.png")
    (src / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (src / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for k, ts in enumerate(np.arange(0.99, 1.25, 0.02)):
        q = _quat_y(0.1 * k)
        gt.append(f"{ts:.4f} 1.0 2.0 {0.5 + 0.01 * k:.3f} {q[0]} {q[1]:.6f} {q[2]} {q[3]:.6f}")
    (src / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return src


SCENE = "scene0000_00"


def make_scannet(root: Path) -> Path:
    """A ScanNet scene folder: mesh + labels PLY, <scene>.txt with axisAlignment,
    intrinsic_color.txt, intrinsic_depth.txt, 2 frames with pose/<i>.txt."""
    src = root / SCENE
    for d in ("color", "depth", "pose", "intrinsic"):
        (src / d).mkdir(parents=True)
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (40, 3))
    cols = rng.integers(0, 255, (40, 3)).astype(np.uint8)
    write_ply(src / f"{SCENE}_vh_clean_2.ply", pts, cols)
    lab = rng.integers(0, 41, 40).astype(np.uint16)
    write_ply(src / f"{SCENE}_vh_clean_2.labels.ply", pts, cols, {"label": lab})
    c, s = math.cos(0.3), math.sin(0.3)
    A = [c, -s, 0, 0.5, s, c, 0, -0.2, 0, 0, 1, 0.1, 0, 0, 0, 1]
    (src / f"{SCENE}.txt").write_text(
        "colorHeight = 968\naxisAlignment = " + " ".join(f"{v:.6g}" for v in A) + "\n"
    )
    K = "4 0 3.5 0\n0 4 2.5 0\n0 0 1 0\n0 0 0 1\n"
    (src / "intrinsic" / "intrinsic_color.txt").write_text(K)
    (src / "intrinsic" / "intrinsic_depth.txt").write_text(K)
    for i in (0, 1):
        Image.fromarray(np.full((H, W, 3), i * 20, np.uint8)).save(src / "color" / f"{i}.jpg")
        Image.fromarray(np.full((H, W), 1500, np.uint16)).save(src / "depth" / f"{i}.png")
        T = f"1 0 0 {0.1 * i}\n0 1 0 0\n0 0 1 1.2\n0 0 0 1\n"
        (src / "pose" / f"{i}.txt").write_text(T)
    return src


class Seeds:
    """Every seed built once per session; :meth:`copy` gives a fresh working copy."""

    def __init__(self, root: Path) -> None:
        self.root = root
        self.work = root / "work"
        self.labelled = make_labelled_scan(root / "seeds" / "labelled", place=True)
        self.labelled_ascii = make_labelled_scan(root / "seeds" / "ascii", binary=False)
        self.fuse = make_fuse_scan(root / "seeds" / "fuse")
        self.segment = make_sim_segment_scan(root / "seeds" / "segment")
        self.tum = make_tum(root / "seeds" / "tum")
        self.scannet = make_scannet(root / "seeds" / "scannet")
        self._model_dir = root / "seeds" / "model"
        self._model_dir.mkdir(parents=True)
        self.model = None

    def onnx_model(self) -> Path:
        if self.model is None:
            self.model = make_onnx_model(self._model_dir / "m.onnx")
        return self.model

    def copy(self, seed: Path, name: str | None = None) -> Path:
        """A fresh copy of ``seed`` under work/ (the previous one removed)."""
        dst = self.work / (name or seed.name)
        if dst.exists():
            shutil.rmtree(dst)
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copytree(seed, dst)
        return dst
