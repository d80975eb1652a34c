"""The astronaut run folder (:data:`PIPELINE`): its logs, outputs and record fields, and how the report reads a
run: each query's predicted centre, its candidates drawn on their extents (else at their projected centres), the
candidates' rasters as the basemap, the subset and status tables."""

from __future__ import annotations

import datetime as dt
from pathlib import Path
from typing import Callable, Iterable

import shapely

from geoloc.astronaut.dataset import load_dataset, open_candidate
from geoloc.astronaut.evaluate import format_cell
from geoloc.errors import GeolocError
from geoloc.georef.raster import GeoRaster
from geoloc.localization.record import Status
from geoloc.run.log import iter_records
from geoloc.run.pipelines import PipelineSpec, register


class _ReportView:
    """An astronaut run for the report: its dataset (when it can still be read) gives the photos and candidates."""

    def __init__(self, out_dir: Path, settings: dict, records: list[dict], note: Callable[[str], None]):
        self.out_dir, self.records = out_dir, records
        self.index = {r[PIPELINE.key]: i for i, r in enumerate(records)}
        self.photos: dict[int, Path] = {}
        self.specs: list[tuple] = []  # (query id, CandidateSpec) of the run's queries
        try:
            queries = [q for q in load_dataset(settings["dataset"]).queries if q.query_id in self.index]
            self.specs = [(q.query_id, s) for q in queries for s in q.candidates]
            self.photos = {self.index[q.query_id]: Path(q.image) for q in queries if q.image}
        except (KeyError, GeolocError, OSError) as exc:
            note(f"candidate extents and reference quicklooks left out: the dataset cannot be read ({exc})")
        self.candidates = {(qid, s.rank): s for qid, s in self.specs}

    def features(self, simplify: bool):
        for i, r in enumerate(self.records):
            if r.get("centre"):
                yield "centre", i, shapely.Point(r["centre"]), False, {}
        log = self.out_dir / PIPELINE.related[0]
        rows = {(x[PIPELINE.key], x["rank"]): x for x in iter_records(log)} if log.is_file() else {}
        drawn = set()
        for qid, spec in self.specs:
            rec = rows.get((qid, spec.rank))
            if rec is None or spec.footprint is None:
                continue
            yield self._candidate(qid, spec.rank, rec, spec.footprint, simplify)
            drawn.add((qid, spec.rank))
        for (qid, rank), rec in rows.items():  # no extent known: the candidate's projected centre
            if (qid, rank) not in drawn and rec.get("centre") and qid in self.index:
                yield self._candidate(qid, rank, rec, shapely.Point(rec["centre"]), False)

    def _candidate(self, qid: str, rank: int, rec: dict, geom, simplify: bool) -> tuple:
        kind = "candidate_accepted" if rec["status"] == Status.LOCALIZED else "candidate_rejected"
        props = {
            "rank": rank,
            "status": rec["status"],
            "reason": rec.get("reason") or "",
            "inliers": rec.get("inliers"),
            "pair_confidence": rec.get("pair_confidence"),
        }
        return kind, self.index[qid], geom, simplify, props

    def references(self) -> Iterable[GeoRaster]:
        seen = set()
        for _, spec in self.specs:
            if spec.path is None or spec.path in seen:
                continue
            seen.add(spec.path)
            try:
                yield open_candidate(spec).raster
            except GeolocError:
                continue

    def reference(self, record: dict, rank: int | None = None) -> GeoRaster | None:
        """The query's deciding candidate (or candidate ``rank``: a query not localized, its best attempt)."""
        spec = self.candidates.get((record[PIPELINE.key], record.get("rank") if rank is None else rank))
        return open_candidate(spec).raster if spec is not None else None

    def corners(self, record: dict) -> None:
        return None  # a query's placement is in its kept evidence only


def summary_tables(summary: dict) -> list[dict]:
    tables = []
    if summary.get("subsets"):
        tables.append(
            {
                "title": "Success rate by AIMS subset",
                "columns": ["subset", "over localizable", "over all"],
                "rows": [
                    [
                        row["subset"],
                        format_cell(row["localizable"]["success"], row["localizable"]["n"]),
                        format_cell(row["all"]["success"], row["all"]["n"]),
                    ]
                    for row in summary["subsets"]
                ],
            }
        )
    if summary.get("query_status"):
        tables.append(
            {
                "title": "Queries by status",
                "columns": ["status", "queries"],
                "rows": [[k, str(v)] for k, v in sorted(summary["query_status"].items())],
            }
        )
    return tables


PIPELINE = register(
    PipelineSpec(
        name="astronaut",
        log="queries.jsonl",
        related=("candidates.jsonl",),
        key="query_id",
        geojson="footprints.geojson",
        gpkg="footprints.gpkg",
        # taken aboard the ISS: not before its first module was launched
        earliest=dt.datetime(1998, 11, 20, tzinfo=dt.timezone.utc),
        correct="success",
        report_view=_ReportView,
        summary_tables=summary_tables,
    )
)
