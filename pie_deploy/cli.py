"""The ``pie-deploy`` command line.

Each verb lives in its own module under :mod:`pie_deploy.commands` and registers itself on :data:`app`.
User errors (:class:`~pie_deploy.errors.UserError`) end in one line on stderr and exit code 2; a check that runs
and fails (:class:`~pie_deploy.errors.CheckFailed`) exits 1. No traceback for either.
"""

from __future__ import annotations

import importlib
import sys

import typer

from pie_deploy import __version__
from pie_deploy.errors import CheckFailed, UserError

app = typer.Typer(
    name="pie-deploy",
    help="Run and validate PIE parkour policies on the DEEP Robotics Lite3, real or simulated.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

#: Verb modules, in the order ``--help`` lists them.
COMMAND_MODULES: list[str] = [
    "export",
    "inspect",
    "report",
    "parity",
    "sim_check",
    "run",
    "calibrate",
    "sysid",
    "fake_robot",
    "record",
    "train",
]


def _version(value: bool) -> None:
    if value:
        typer.echo(f"pie-deploy {__version__}")
        raise typer.Exit()


@app.callback()
def main(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
) -> None:
    """Run and validate PIE parkour policies on the DEEP Robotics Lite3, real or simulated."""


for _name in COMMAND_MODULES:
    importlib.import_module(f"pie_deploy.commands.{_name}").register(app)


def run() -> None:
    """Console-script entry point: maps user errors and failed checks onto one line and an exit code.

    Usage errors (unknown verb, bad option) are click's own: usage text and exit code 2.
    """
    try:
        app()
    except UserError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(exc.exit_code)
    except CheckFailed as exc:
        typer.echo(f"check failed: {exc}", err=True)
        sys.exit(exc.exit_code)


if __name__ == "__main__":
    run()
