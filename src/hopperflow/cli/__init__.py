"""The ``hopperflow`` command line: thin wrappers that parse, call the library and print.

Each module in this package defines ``COMMANDS``, a list of click commands; they are found and
registered here, so a new command is one new module.  Input errors (any
:class:`hopperflow.errors.HopperflowError`) print one line ``error: ...`` to stderr and exit with
status 2, never a traceback.
"""
from __future__ import annotations

import importlib
import inspect
import pkgutil
import sys

import click

from .. import __version__
from ..errors import HopperflowError

__all__ = ["cli", "main"]


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="hopperflow")
def cli() -> None:
    """hopperflow: stochastic dynamics of granular hopper flow and clogging."""


def _summary(command: click.Command) -> str:
    """The first paragraph of a command's help, on one line: click's own short help ends at the
    first full stop, which cuts "Fig. 1(c)" and "(paper Eqs. 2-4)" to "Fig." and "(paper Eqs."."""
    text = inspect.cleandoc(command.help or "").split("\n\n", 1)[0]
    return " ".join(text.split())


def _register() -> None:
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        for command in getattr(module, "COMMANDS", ()):
            _summaries(command)
            cli.add_command(command)


def _summaries(command: click.Command) -> None:
    if not command.short_help:
        command.short_help = _summary(command)
    for sub in getattr(command, "commands", {}).values():
        _summaries(sub)


_register()


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit status (0 ok, 1 failure, 2 bad input)."""
    try:
        rv = cli.main(args=argv, prog_name="hopperflow", standalone_mode=False)
    except HopperflowError as exc:
        click.echo(f"error: {exc}", err=True)
        return _exit(2, argv)
    except click.UsageError as exc:
        # one line, like every other input error; `--help` shows the usage
        hint = f" (see 'hopperflow {exc.ctx.command_path.split(' ', 1)[1]} --help')" if exc.ctx and " " in exc.ctx.command_path else ""
        click.echo(f"error: {exc.format_message()}{hint}", err=True)
        return _exit(2, argv)
    except click.exceptions.Exit as exc:
        return _exit(exc.exit_code, argv)
    except click.ClickException as exc:
        exc.show()
        return _exit(exc.exit_code, argv)
    except click.exceptions.Abort:
        click.echo("aborted", err=True)
        return _exit(130, argv)
    except (FileNotFoundError, PermissionError, IsADirectoryError, NotADirectoryError) as exc:
        name = exc.filename if getattr(exc, "filename", None) else ""
        click.echo(f"error: {name}: {exc.strerror or exc}" if name else f"error: {exc}", err=True)
        return _exit(2, argv)
    return _exit(rv if isinstance(rv, int) else 0, argv)


def _exit(code: int, argv) -> int:
    # called as a console script (argv is None): exit; called from Python (tests): return the code
    if argv is None:
        sys.exit(code)
    return code
