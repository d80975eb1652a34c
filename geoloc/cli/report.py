"""``geoloc report OUT``: the interactive map report of a finished run (``OUT/report.html``), also written at
the end of ``astronaut``, ``uav`` and ``bench`` runs unless ``--no-report``; those runs also write the STAC
metadata of their exports (``OUT/stac/``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Iterable, Optional
from urllib.parse import urlsplit

import typer

from geoloc.cli.common import FormatOpt, OutputFormat, err_console, handle_errors, print_json
from geoloc.errors import GeolocError
from geoloc.export.stac import write_run_stac
from geoloc.georef.raster import GeoRaster
from geoloc.report.page import write_report
from geoloc.run.log import iter_records
from geoloc.run.pipelines import find_pipeline


def _tile_template(value: str | None) -> str | None:
    """An http(s) URL template holding ``{z}``, ``{x}`` and ``{y}``."""
    if value is None:
        return None
    scheme = urlsplit(value).scheme.lower()
    if scheme not in ("http", "https"):
        raise typer.BadParameter(f"the tile URL template must be an http(s) URL, not {scheme or 'a'}: URL")
    missing = [p for p in ("{z}", "{x}", "{y}") if p not in value]
    if missing:
        raise typer.BadParameter(
            f"the tile URL template lacks {', '.join(missing)} (e.g. https://host/{{z}}/{{x}}/{{y}}.png)"
        )
    return value


TilesOpt = Annotated[
    Optional[str],
    typer.Option(
        "--tiles",
        callback=_tile_template,
        help="Tile URL template drawn under the map, e.g. https://tile.example.org/{z}/{x}/{y}.png (the page "
        "then loads tiles from it; without it the page fetches nothing).",
    ),
]


def write_stac_for_run(out: Path) -> Path | None:
    """The STAC metadata of a finished run folder (``OUT/stac/``), its pipeline told by the record log it holds (the
    report registers every pipeline); the Collection's path, or None when it exported nothing."""
    spec = find_pipeline(out)
    return write_run_stac(out, iter_records(out / spec.log), spec.name) if spec is not None else None


def finish_run(out: Path, no_report: bool, stac: bool = True, references: Iterable[GeoRaster] | None = None) -> None:
    """After a run: its STAC metadata (when ``stac`` and it exported photos) and, unless ``no_report``, its
    report. Neither failing fails the finished run: a warning says why."""
    steps = ([("STAC metadata", lambda: write_stac_for_run(out))] if stac else []) + (
        [] if no_report else [("report", lambda: write_report(out, references))]
    )
    for what, step in steps:
        try:
            path = step()
        except (GeolocError, OSError, ValueError) as exc:
            err_console.print(f"[yellow]warning:[/yellow] {what} not written: {exc}", highlight=False)
            continue
        if path is not None:
            err_console.print(f"[dim]{what}: {path}[/dim]", highlight=False)


@handle_errors
def report_command(
    out: Annotated[
        Path,
        typer.Argument(help="The --out folder of a geoloc astronaut, uav or bench run.", exists=True, file_okay=False),
    ],
    tiles: TilesOpt = None,
    fmt: FormatOpt = OutputFormat.table,
):
    """Write OUT/report.html: footprints, centres, tracks, candidates and placed photos on a map, with the run's
    tables; one offline HTML file."""
    path = write_report(out, tiles=tiles)
    if fmt is OutputFormat.json:
        print_json({"report": str(path), "bytes": path.stat().st_size})
    else:
        typer.echo(str(path))


def register(app: typer.Typer) -> None:
    app.command("report")(report_command)
