"""``geoloc aligners``: every known aligner, its kind, and whether it can run here (and why not)."""

from __future__ import annotations

import typer
from rich.console import Console
from rich.table import Table

from geoloc.aligners.registry import available, get_aligner_class, list_aligners
from geoloc.cli.common import FormatOpt, OutputFormat, handle_errors, print_json


def aligner_rows() -> list[dict]:
    """One row per aligner name: ``{"name", "kind", "available", "reason"}``.

    An aligner whose module cannot be imported (missing optional dependency) is listed as unavailable
    with the import error as reason, never skipped.
    """
    rows = []
    for name in list_aligners():
        try:
            kind = get_aligner_class(name).kind
        except Exception as exc:  # an import error of a plug-in must not hide the others
            rows.append(
                {
                    "name": name,
                    "kind": None,
                    "available": False,
                    "reason": f"cannot import: {type(exc).__name__}: {exc}",
                }
            )
            continue
        try:
            status = available(name)
            ok, reason = bool(status), status.reason
        except Exception as exc:
            ok, reason = False, f"availability check failed: {type(exc).__name__}: {exc}"
        rows.append({"name": name, "kind": kind, "available": ok, "reason": reason})
    return rows


@handle_errors
def aligners_command(
    output_format: FormatOpt = OutputFormat.table,
):
    """List the aligners: name, kind (sparse / semi-dense / dense), available here, and why not."""
    rows = aligner_rows()
    if output_format is OutputFormat.json:
        print_json(rows)
        return
    table = Table(title="aligners")
    for col in ("name", "kind", "available", "reason"):
        table.add_column(col)
    for r in rows:
        table.add_row(
            r["name"], r["kind"] or "?", "[green]yes[/green]" if r["available"] else "[red]no[/red]", r["reason"] or ""
        )
    Console(soft_wrap=True).print(table)


def register(app: typer.Typer) -> None:
    app.command("aligners")(aligners_command)
