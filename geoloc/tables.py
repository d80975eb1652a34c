"""CSV tables with named columns, read the same way by every dataset reader, and the cells of the tables a run
shows."""

from __future__ import annotations

import csv
from pathlib import Path

from geoloc.errors import InputError


def read_csv(path: Path, required: tuple[str, ...], optional: tuple[str, ...] | None = None) -> list[dict]:
    """Rows as dicts of stripped strings (a UTF-8 BOM is ignored).

    Raises :class:`InputError` naming the file when it is missing, when a ``required`` column is
    absent, or — when ``optional`` is given — when a column is neither required nor optional.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("table file not found", path=path)
    try:
        return _read(path, required, optional)
    except (UnicodeDecodeError, csv.Error) as exc:
        raise InputError(
            f"not a readable UTF-8 CSV table ({exc})", path=path, hint="save the table as UTF-8 CSV"
        ) from exc


def _read(path: Path, required: tuple[str, ...], optional: tuple[str, ...] | None) -> list[dict]:
    with open(path, newline="", encoding="utf-8-sig") as fh:
        reader = csv.DictReader(fh)
        header = [h.strip() for h in (reader.fieldnames or [])]
        missing = [c for c in required if c not in header]
        if missing:
            extra = f"; optional: {', '.join(optional)}" if optional else ""
            raise InputError(
                f"missing column(s) {', '.join(missing)}", path=path, hint=f"required: {', '.join(required)}{extra}"
            )
        if optional is not None:
            unknown = [c for c in header if c not in required + optional]
            if unknown:
                raise InputError(
                    f"unknown column(s) {', '.join(unknown)}",
                    path=path,
                    hint=f"optional columns: {', '.join(optional)}",
                )
        return [
            {
                (k or "").strip(): (v or "").strip() if isinstance(v, str) or v is None else v
                for k, v in row.items()
                if k
            }
            for row in reader
        ]


def number_cell(v, spec: str = ".1f") -> str:
    """A number in a table cell, ``–`` when unknown."""
    return "–" if v is None else format(v, spec)
