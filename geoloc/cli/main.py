"""``geoloc`` entry point: one module per command, registered here."""

from __future__ import annotations

import signal

import typer

from geoloc import __version__
from geoloc.cli.common import JsonUsageErrors
from geoloc.errors import Interrupted

app = typer.Typer(
    add_completion=False, no_args_is_help=True, cls=JsonUsageErrors, help="Geolocalize astronaut photos and UAV frames."
)


def _version(value: bool):
    if value:
        typer.echo(f"geoloc {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
):
    """Geolocalize astronaut photos and UAV frames against georeferenced imagery."""


_COMMANDS: list[str] = [
    "aligners_cmd",
    "align",
    "uav",
    "levirgm",
    "bench",
    "astronaut",
    "train",
    "steerer",
    "report",
]  # command modules under geoloc.cli, each with register(app)

for _name in _COMMANDS:
    __import__(f"geoloc.cli.{_name}", fromlist=["register"]).register(app)


def _interrupt(signum, frame):
    raise Interrupted(signum)


def main() -> None:
    signal.signal(signal.SIGTERM, _interrupt)  # a kill unwinds like Ctrl-C: outputs written, lock released
    app()
