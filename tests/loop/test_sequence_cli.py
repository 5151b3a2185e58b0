"""The sequence folder reader and the loop CLI's one-line errors on bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from semloc.cli.app import main
from semloc.errors import FormatError, InputError
from semloc.io.poses import write_tum
from semloc.loop.sequence import read_sequence


def _run(capsys, *args):
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def _sequence(folder, n=4, stamps=None, poses=True):
    """A tiny sequence folder: n frames of 8x6 images."""
    for sub in ("rgb", "depth", "labels"):
        (folder / sub).mkdir(parents=True)
    for i in range(n):
        Image.fromarray(np.zeros((6, 8, 3), np.uint8)).save(folder / "rgb" / f"{i:06d}.png")
        Image.fromarray(np.full((6, 8), 1500, np.uint16)).save(folder / "depth" / f"{i:06d}.png")
        Image.fromarray(np.zeros((6, 8), np.uint8)).save(folder / "labels" / f"{i:06d}.png")
    t = np.arange(n) * 0.2 if stamps is None else np.asarray(stamps, float)
    (folder / "timestamps.txt").write_text("".join(f"{v}\n" for v in t))
    if poses:
        P = np.tile(np.eye(4), (n, 1, 1))
        P[:, 0, 3] = np.arange(n) * 0.1
        write_tum(folder / "poses.txt", t, P)
    doc = {
        "format": "semloc-scan/1",
        "name": "seq",
        "label_set": "sunrgbd37",
        "intrinsics": {"width": 8, "height": 6, "fx": 7.0, "fy": 7.0, "cx": 3.5, "cy": 2.5},
        "sequence": {"format": "semloc-sequence/1", "frames": n},
    }
    (folder / "scan.json").write_text(json.dumps(doc))
    return folder


def test_reads_a_sequence(tmp_path):
    seq = read_sequence(_sequence(tmp_path / "s"))
    assert len(seq) == 4 and seq.poses.shape == (4, 4, 4)
    assert seq.poses[3, 0, 3] == pytest.approx(0.3)
    assert seq.truth is None and seq.sim is None and len(seq.labels) == 4


def test_unsorted_timestamps(tmp_path):
    folder = _sequence(tmp_path / "s", stamps=[0.0, 0.2, 0.1, 0.3])
    with pytest.raises(FormatError, match="line 3: timestamps must be strictly increasing"):
        read_sequence(folder)


def test_missing_odometry(tmp_path):
    folder = _sequence(tmp_path / "s", poses=False)
    with pytest.raises(InputError, match=r"poses\.txt: missing"):
        read_sequence(folder)


def test_not_a_sequence(tmp_path):
    folder = _sequence(tmp_path / "s")
    doc = json.loads((folder / "scan.json").read_text())
    del doc["sequence"]
    (folder / "scan.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match="not a trajectory sequence"):
        read_sequence(folder)


def test_frame_count_mismatch(tmp_path):
    folder = _sequence(tmp_path / "s")
    (folder / "depth" / "000003.png").unlink()
    with pytest.raises(InputError, match="3 images for 4 poses"):
        read_sequence(folder)


def test_bad_sim_json(tmp_path):
    folder = _sequence(tmp_path / "s")
    (folder / "sim.json").write_text(json.dumps(
        {"format": "semloc-sim-sequence/1", "frame_room": ["a"], "visits": [], "revisits": []}
    ))  # fmt: skip
    with pytest.raises(FormatError, match="frame_room"):
        read_sequence(folder)


@pytest.mark.parametrize(
    ("visits", "revisits", "message"),
    [
        ([{"room": "a", "first": 0, "last": 3}], [{"room": "a", "visit": 99}], r"revisits\[0\]"),
        ([{"room": "a", "first": 0, "last": 3}], [{"visit": -1}], r"revisits\[0\]"),
        ([{"room": "a", "first": 0, "last": 3}], ["x"], r"revisits\[0\]"),
        ([{"room": "a", "first": "0", "last": 3}], [], r"visits\[0\]"),
        ([{"first": 0, "last": 3}], [], r"visits\[0\]"),
    ],
)
def test_sim_json_visits_must_index_the_sequence(tmp_path, visits, revisits, message):
    # an out-of-range revisit was an IndexError deep in the evaluation of a whole run
    folder = _sequence(tmp_path / "s")
    (folder / "sim.json").write_text(json.dumps(
        {"format": "semloc-sim-sequence/1", "frame_room": ["a"] * 4, "visits": visits,
         "revisits": revisits}
    ))  # fmt: skip
    with pytest.raises(FormatError, match=message):
        read_sequence(folder)


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda f: _sequence(f, stamps=[0.0, 0.2, 0.2, 0.4]), "strictly increasing"),
        (lambda f: _sequence(f, poses=False), "poses.txt: missing"),
    ],
)
def test_loop_cli_bad_input_is_one_line(tmp_path, capsys, make, message):
    folder = make(tmp_path / "s")
    code, out, err = _run(capsys, "loop", folder, "--json")
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and message in err and "Traceback" not in err
    assert not (folder / "loop").exists()  # nothing half written


@pytest.mark.parametrize(
    ("option", "value"),
    [("--submap", "3,270"), ("--submap", "a,b,c"), ("--odometry-noise", "1,2,3"),
     ("--kernel", "tukey"), ("--submap", "3,270,0"), ("--submap", "3,270,inf"),
     ("--submap", "nan,270,30"), ("--odometry-noise", "0,0,0,0"),
     ("--odometry-noise", "inf,0,0,0"), ("--overlap", "1"), ("--exclude-seconds", "nan"),
     ("--exclude-seconds", "inf"), ("--exclude-seconds", "-1")],
)  # fmt: skip
def test_loop_cli_bad_options_are_one_line(tmp_path, capsys, option, value):
    folder = _sequence(tmp_path / "s")
    code, out, err = _run(capsys, "loop", folder, option, value)
    assert code == 1 and out == ""
    assert err.count("\n") == 1 and "Traceback" not in err
    assert option in err, err  # the message names the option
    assert not (folder / "loop").exists()


def test_loop_out_that_is_a_file_fails_before_the_work(tmp_path, capsys):
    folder = _sequence(tmp_path / "s")
    (tmp_path / "f").write_text("x")
    code, out, err = _run(capsys, "loop", folder, "--out", tmp_path / "f")
    assert out == ""
    assert (
        code == 1 and err.count("\n") == 1 and "not a folder" in err and str(tmp_path / "f") in err
    )


def test_odometry_noise_needs_a_floor():
    from semloc.loop.posegraph import OdometryNoise

    with pytest.raises(InputError, match="t0 and r0"):
        OdometryNoise(0.0, 0.1, 0.5, 2.0)  # a standstill step: zero variance
    with pytest.raises(InputError, match="t0 and r0"):
        OdometryNoise(float("inf"), 0.1, 0.5, 2.0)
    info = OdometryNoise(0.01, 0.0, 1.0, 0.0).information(np.eye(4))  # hand-computed:
    np.testing.assert_allclose(np.diag(info), [1 / np.radians(1.0) ** 2] * 3 + [1e4] * 3)


def test_relocalise_without_database_is_one_line(tmp_path, capsys):
    folder = _sequence(tmp_path / "s")
    code, _, err = _run(capsys, "relocalise", tmp_path / "none.db", folder, "--json")
    assert code == 1 and err.count("\n") == 1 and "none.db" in err


@pytest.mark.parametrize("name", ["poses.txt", "groundtruth.txt"])
def test_pose_times_must_be_the_frames_times(tmp_path, name):
    folder = _sequence(tmp_path / "s")
    if name == "groundtruth.txt":
        (folder / name).write_text((folder / "poses.txt").read_text())
        read_sequence(folder)  # the same times: fine
    lines = (folder / name).read_text().splitlines(keepends=True)
    data = [i for i, line in enumerate(lines) if line.strip() and not line.startswith("#")]
    lines[data[1]], lines[data[2]] = lines[data[2]], lines[data[1]]  # two poses swapped
    (folder / name).write_text("".join(lines))
    with pytest.raises(FormatError, match=r"pose 2 is at time 0\.4") as err:
        read_sequence(folder)
    assert name in str(err.value)
