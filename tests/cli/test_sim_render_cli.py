"""``semloc sim --render``: folders that ``semloc check`` accepts and ``describe`` reads."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from semloc.cli.app import app, main
from semloc.io.scan import find_scans

runner = CliRunner()


@pytest.mark.slow
def test_sim_render_check_and_describe(tmp_path):
    out = tmp_path / "ds"
    args = ["sim", str(out), "--render", "--rooms", "2", "--scans", "2", "--frames", "3"]
    res = runner.invoke(app, [*args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    scans = find_scans(out)
    assert doc["scans"] == len(scans) == 4 and doc["frames"] == 12
    for path in scans:
        res = runner.invoke(app, ["check", str(path)])
        assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["describe", str(scans[0]), "--json"])
    assert res.exit_code == 0, res.output
    place = json.loads(res.stdout)
    assert place["objects"] > 0 and place["words"] > 0


def test_sim_render_bad_flags(tmp_path, capsys):
    assert main(["sim", str(tmp_path / "x"), "--render", "--conditions", "dim,moon"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "unknown condition(s) 'moon'" in err
    assert main(["sim", str(tmp_path / "x"), "--render", "--frames", "0"]) == 1
    assert "--frames must be at least 1" in capsys.readouterr().err
    assert main(["sim", str(tmp_path / "x"), "--frames", "5", "--conditions", "dim"]) == 1
    assert "--frames, --conditions only apply with --render" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_sim_render_human_summary(tmp_path):
    res = runner.invoke(
        app, ["sim", str(tmp_path), "--render", "--rooms", "1", "--scans", "1", "--frames", "2"]
    )
    assert res.exit_code == 0, res.output
    assert "rendered 1 scans (2 frames)" in res.stderr


def test_fusing_ground_truth_semantics_reproduces_the_cloud_labels(tmp_path):
    """Poses, intrinsics and depth as written agree with fusion's projection: fusing
    one-hot per-pixel probabilities made from labels/ gives the cloud's labels back."""
    import numpy as np
    from PIL import Image

    from semloc.io.ply import read_ply

    out = tmp_path / "ds"
    args = ["sim", str(out), "--render", "--rooms", "1", "--scans", "1", "--frames", "3"]
    assert runner.invoke(app, args).exit_code == 0
    scan = find_scans(out)[0]
    (scan / "semantics").mkdir()
    for path in sorted((scan / "labels").glob("*.png")):
        lab = np.asarray(Image.open(path)).astype(np.intp)
        probs = np.full((*lab.shape, 37), 0.01 / 36, np.float16)
        np.put_along_axis(probs, np.clip(lab - 1, 0, 36)[..., None], np.float16(0.99), axis=2)
        np.savez(scan / "semantics" / f"{path.stem}.npz", probs=probs)
    res = runner.invoke(app, ["fuse", str(scan), "--json"])
    assert res.exit_code == 0, res.output
    truth = read_ply(scan / "cloud.ply").properties["label"]
    fused = read_ply(scan / "fused.ply").properties["label"]
    seen = fused > 0
    assert seen.mean() > 0.95
    assert (fused[seen] == truth[seen]).mean() > 0.97
