"""docs/options.md is the command tree's own help, and says so."""

from __future__ import annotations

from pathlib import Path

import typer

from semloc.cli.reference import render

PAGE = Path(__file__).resolve().parents[2] / "docs" / "options.md"


def test_options_page_is_current():
    # a changed option, default or help text without `make docs` fails here
    assert PAGE.read_text() == render(), "docs/options.md is stale: run `make docs`"


def test_every_command_and_option_is_on_the_page():
    from semloc.cli.app import app

    text = render()
    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="semloc")
    for name in root.list_commands(ctx):
        assert f"## `semloc {name}`" in text
    db = root.get_command(ctx, "db")
    for name in db.list_commands(ctx):
        assert f"## `semloc db {name}`" in text
    assert "| `--max-false-accept <float" in text  # calibrate's, documented nowhere else
    assert "| `-h, --help`" not in text  # every command has it: not a row


def test_a_new_option_changes_the_page():
    app = typer.Typer()

    @app.command()
    def one(flag: bool = typer.Option(False, help="A flag.")) -> None:
        """One command."""

    @app.command()
    def two(size: int = typer.Option(3, help="A size.")) -> None:
        """Another."""

    page = render(app)
    assert "## `semloc one`" in page and "## `semloc two`" in page
    assert "| `--flag / --no-flag` | A flag. [default: no-flag] |" in page
    assert "| `--size <int>` | A size. [default: 3] |" in page
