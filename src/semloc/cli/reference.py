"""The options reference (``docs/options.md``), written from the command tree itself.

``python -m semloc.cli.reference > docs/options.md`` (``make docs``) lists every command
and subcommand of ``semloc`` with its arguments and options as ``--help`` prints them
(each parameter's own help record: names, value, help text, default). A test compares
the page with the tree, so the page cannot drift from the commands.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from typing import Any

HEADER = """\
# Every command's options

Written from the commands themselves by `make docs` (`python -m semloc.cli.reference >
docs/options.md`); a test fails when this page and the commands differ, so what is
here is what `semloc COMMAND --help` prints. What the commands do together, how they
report and the JSON they print: `docs/cli.md`. File formats: `docs/formats.md`.
"""


def _commands(cmd: Any, path: tuple[str, ...], ctx: Any) -> Iterator[tuple[tuple[str, ...], Any]]:
    """(path, command) of ``cmd`` and every subcommand below it, in ``--help`` order."""
    yield path, cmd
    list_commands = getattr(cmd, "list_commands", None)
    if list_commands is None:
        return
    for name in list_commands(ctx):
        sub = cmd.get_command(ctx, name)
        if sub is not None and not getattr(sub, "hidden", False):
            yield from _commands(sub, (*path, name), ctx)


def _cell(text: str) -> str:
    """One table cell: whitespace folded, pipes escaped."""
    return " ".join(str(text).split()).replace("|", "\\|")


def _summary(cmd: Any) -> str:
    """The first paragraph of a command's help."""
    text = (cmd.help or "").strip()
    return " ".join(text.split("\n\n")[0].split())


def render(app: Any = None) -> str:
    """The markdown of ``docs/options.md`` for ``app`` (the ``semloc`` command when None)."""
    import typer

    if app is None:
        from .app import app
    root = typer.main.get_command(app)
    ctx = typer.Context(root, info_name="semloc")
    out = [HEADER]
    for path, cmd in _commands(root, ("semloc",), ctx):
        if len(path) == 1:
            continue
        sub_ctx = typer.Context(cmd, info_name=path[-1], parent=ctx)
        out.append(f"\n## `{' '.join(path)}`\n\n")
        summary = _summary(cmd)
        if summary:
            out.append(f"{summary}\n")
        usage = " ".join(cmd.collect_usage_pieces(sub_ctx))
        out.append(f"\n`{' '.join(path)} {usage}`\n")
        if getattr(cmd, "list_commands", None) is not None:
            names = [
                n
                for n in cmd.list_commands(sub_ctx)
                if not getattr(cmd.get_command(sub_ctx, n), "hidden", False)
            ]
            out.append("\nSubcommands: " + ", ".join(f"`{n}`" for n in names) + ".\n")
            continue
        rows = []
        for param in cmd.params:
            record = param.get_help_record(sub_ctx)
            if record is None or "--help" in param.opts:
                continue
            name, help_text = record
            rows.append(f"| `{_cell(name)}` | {_cell(help_text)} |")
        if rows:
            out.append("\n| argument / option | what it does, and its default |\n")
            out.append("|---|---|\n")
            out.append("\n".join(rows) + "\n")
    return "".join(out)


def main() -> None:
    sys.stdout.write(render())


if __name__ == "__main__":
    main()
