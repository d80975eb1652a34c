"""The JSON Schemas of data_specs/ (shipped as package data, ``geoloc/specs``), for checking records as they are
read back: a log line that is valid JSON but not a record of its log (a field missing, a centre of ``[999, 999]``)
is told apart from a torn line, and named."""

from __future__ import annotations

import functools
import json
from pathlib import Path

SPECS = Path(__file__).resolve().parents[1] / "specs"

#: The schema of each run log, by file name (every pipeline names its logs so).
LOG_SCHEMAS = {
    "frames.jsonl": "uav-frame",
    "queries.jsonl": "astronaut-query-record",
    "candidates.jsonl": "astronaut-candidate-record",
    "search.jsonl": "astronaut-search-record",
}


@functools.cache
def _validators() -> dict:
    import jsonschema
    from referencing import Registry, Resource

    schemas = {p.name.removesuffix(".schema.json"): json.loads(p.read_text()) for p in SPECS.glob("*.schema.json")}
    registry = Registry().with_resources((s["$id"], Resource.from_contents(s)) for s in schemas.values())
    return {name: jsonschema.Draft202012Validator(s, registry=registry) for name, s in schemas.items()}


def problem(doc, schema: str) -> str | None:
    """Why ``doc`` does not match data_specs/``schema``.schema.json (the first error, one line), or None."""
    from jsonschema.exceptions import best_match

    error = best_match(_validators()[schema].iter_errors(doc))
    if error is None:
        return None
    where = "/".join(str(p) for p in error.absolute_path)
    message = error.message if len(error.message) <= 200 else error.message[:199] + "…"
    return f"{where}: {message}" if where else message


def log_schema(path: str | Path) -> str | None:
    """The schema of the run log ``path`` (by its file name), None for another file."""
    return LOG_SCHEMAS.get(Path(path).name)
