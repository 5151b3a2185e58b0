"""The README's Python API example runs as printed, and says what it prints."""

from __future__ import annotations

import contextlib
import io
import os
import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def _example() -> str:
    text = README.read_text()
    section = text[text.index("## Python API") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_readme_python_example_runs(tmp_path):
    code = _example()
    out = io.StringIO()
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        with contextlib.redirect_stdout(out):
            exec(compile(code, "README.md", "exec"), {"__name__": "readme"})
    finally:
        os.chdir(cwd)
    lines = out.getvalue().splitlines()
    # the comments of the example's print lines are what they print
    promised = re.findall(r"print\(match\.accepted.*# (.*)", code)[0]
    assert lines[0] == promised
    assert (tmp_path / "example.db").exists()
    assert lines[-1] == "0.28"
