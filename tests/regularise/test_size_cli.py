"""``semloc fuse --size-prior-weight``: a bad weight is one error line."""

from __future__ import annotations

from semloc.cli.app import main


def test_bad_size_prior_weight_is_one_error_line(tmp_path, capsys):
    code = main(["fuse", str(tmp_path), "--size-prior", "--size-prior-weight", "-1"])
    out, err = capsys.readouterr()
    assert code == 1 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "size prior weight" in lines[0] and "Traceback" not in err
