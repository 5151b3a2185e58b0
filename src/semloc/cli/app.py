"""The ``semloc`` command. Each subcommand lives in its own module and registers here.

Known errors (:class:`semloc.errors.SemlocError`) become one line on stderr and exit 1;
anything else keeps its traceback.
"""

from __future__ import annotations

import sys

import typer

from ..errors import SemlocError

app = typer.Typer(
    name="semloc",
    help="Recognise indoor places from dense semantic labels.",
    no_args_is_help=True,
    rich_markup_mode=None,  # help texts are plain: brackets such as semloc[dask] stay
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _register() -> None:
    from . import batch, bench, db, demo, evaluate, fuse, importers, loop, scan, segment, sim

    modules = (scan, sim, db, batch, evaluate, demo, bench, segment, fuse, importers, loop)
    for module in modules:
        module.register(app)


_register()

_command = None


def _click_command():
    """The click command typer builds from ``app``, built once per process: rebuilding it
    (typer re-reads every command's signature) costs more than a small command's work."""
    global _command
    if _command is None:
        _command = typer.main.get_command(app)
    return _command


def main(argv: list[str] | None = None) -> int:
    """Console entry point: run the app; a SemlocError or a bad option value is one line
    on stderr and exit 1, bad usage (an unknown option, a missing argument) click's usage
    message and exit 2."""
    try:
        # click returns typer.Exit's code here
        rc = _click_command()(args=argv, standalone_mode=False, prog_name="semloc")
    except SemlocError as exc:
        print(f"semloc: error: {exc}", file=sys.stderr)
        return 1
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        print("semloc: aborted", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("semloc: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:
        try:  # typer bundles click in recent versions
            from typer._click.exceptions import BadParameter, ClickException, MissingParameter
        except ImportError:  # pragma: no cover - older typer with click as a dependency
            from click.exceptions import BadParameter, ClickException, MissingParameter
        if isinstance(exc, BadParameter) and not isinstance(exc, MissingParameter):
            # a bad value of an option or argument: one line naming it, exit 1
            message = " ".join(exc.format_message().split())
            print(f"semloc: error: {message}", file=sys.stderr)
            return 1
        if isinstance(exc, ClickException):  # bad usage: the usage message, exit 2
            exc.show()
            return exc.exit_code
        raise
    return rc if isinstance(rc, int) else 0


if __name__ == "__main__":
    sys.exit(main())
