"""The pipelines a run folder can hold, by name: each declares one :class:`PipelineSpec` (its record logs, the
record field naming an item, its output files, the record fields the report and the STAC export read, and the
hooks through which the report shows one of its runs) and registers it here.

A pipeline's spec is registered when its ``pipeline_spec`` module is imported: its run does, and so does the report,
which shows every pipeline's runs. Code that reads a run folder asks this registry instead of naming a pipeline;
nothing here knows one.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
from pathlib import Path
from typing import Any, Callable, Iterable, Protocol

from geoloc.errors import UnknownNameError
from geoloc.run.schemas import log_schema


class ReportView(Protocol):
    """One run as the report reads it through its pipeline (what :attr:`PipelineSpec.report_view` builds)."""

    #: Item index (in log order) → its photo file: the photos the report drapes and draws match views of.
    photos: dict[int, Path]

    def features(self, simplify: bool) -> Iterable[tuple[str, int, Any, bool, dict]]:
        """The map features the run's GeoJSON does not carry: (kind, item index or -1, shapely geometry, whether
        to simplify it when the run is large, its popup properties)."""

    def references(self) -> Iterable[Any]:
        """The reference rasters (:class:`~geoloc.georef.raster.GeoRaster`) shown as the basemap."""

    def reference(self, record: dict, rank: int | None = None) -> Any:
        """The raster the item of ``record`` was placed on (``rank``: that candidate's instead), or None."""

    def corners(self, record: dict) -> list | None:
        """The placed photo's outer corners TL, TR, BR, BL (lon/lat) from its record alone, or None."""


@dataclasses.dataclass(frozen=True)
class PipelineSpec:
    """What a pipeline's run folder holds and how the report and the STAC export read it.

    ``log`` is the record log (one record per item), ``related`` the logs of rows per item (astronaut: the
    candidates); every log's schema is the one data_specs gives its file name (:data:`geoloc.run.schemas.LOG_SCHEMAS`).
    ``key`` is the record field naming an item, also the GeoJSON property naming it. ``earliest``: the lower bound
    of a capture time nothing tells (STAC). ``aligner``: the record fields naming the deciding aligner, the first
    set wins; ``pair_confidence`` and ``correct`` (whether the placement was right, where the truth is known): the
    record fields holding them, None where the records have none. ``feature_properties``: per GeoJSON feature kind,
    the properties the report keeps for its popups. ``report_view(out_dir, settings, records, note)`` reads one run
    for the report (:class:`ReportView`; ``note(line)`` says what it left out), ``summary_tables(summary)`` turns
    its ``summary.json`` into the report's tables (``{"title", "columns", "rows"}``).
    """

    name: str
    log: str
    key: str
    geojson: str
    gpkg: str
    earliest: dt.datetime
    report_view: Callable[[Path, dict, list[dict], Callable[[str], None]], ReportView]
    summary_tables: Callable[[dict], list[dict]]
    related: tuple[str, ...] = ()
    summary: str = "summary.json"
    aligner: tuple[str, ...] = ("aligner",)
    pair_confidence: str | None = None
    correct: str | None = None
    feature_properties: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        unknown = [name for name in self.logs if log_schema(name) is None]
        if unknown:
            raise ValueError(f"pipeline {self.name}: no record schema for {', '.join(unknown)} (LOG_SCHEMAS)")

    @property
    def logs(self) -> tuple[str, ...]:
        """Every log, the record log first (what :func:`geoloc.run.loop.run_job` takes)."""
        return (self.log, *self.related)

    @property
    def schema(self) -> str:
        """The data_specs schema of its records."""
        return log_schema(self.log)


_REGISTERED: dict[str, PipelineSpec] = {}


def register(spec: PipelineSpec) -> PipelineSpec:
    """Register ``spec`` under its name (returned, to be kept as the pipeline's ``PIPELINE``)."""
    _REGISTERED[spec.name] = spec
    return spec


def registered() -> tuple[PipelineSpec, ...]:
    """Every registered pipeline's spec, in registration order."""
    return tuple(_REGISTERED.values())


def pipeline_spec(name: str) -> PipelineSpec:
    """The spec registered under ``name``."""
    try:
        return _REGISTERED[name]
    except KeyError:
        raise UnknownNameError(
            f"unknown pipeline {name!r}", hint=f"known pipelines: {', '.join(_REGISTERED) or 'none registered'}"
        ) from None


def find_pipeline(out_dir: str | Path) -> PipelineSpec | None:
    """The pipeline whose record log ``out_dir`` holds, None when it holds none."""
    return next((s for s in _REGISTERED.values() if (Path(out_dir) / s.log).is_file()), None)
