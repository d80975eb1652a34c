"""A run folder read into the report's content: items, map features, image overlays, tables and settings.

The pipeline is told by the files the run wrote: ``queries.jsonl`` (astronaut), ``frames.jsonl`` (uav) or
``results.json`` (bench). Map features are the run's own GeoJSON features, one each (so the page draws as
many as the file holds), plus what the GeoJSON does not carry: the astronaut view centres and candidates and
the UAV localized tracks. Large runs are thinned to stay small and fast; every thinning is listed in
``notes`` and shown on the page.

The content is compact, for large runs to load fast: items as columns, features grouped by kind (a *layer* of
the page) with their coordinates in integer millionths of a degree, each line or ring flat and delta-coded.
"""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict
from pathlib import Path
from typing import Iterable

import numpy as np
import shapely
from shapely.geometry import mapping, shape

from geoloc.astronaut.dataset import load_dataset, open_candidate
from geoloc.astronaut.evaluate import format_cell
from geoloc.errors import GeolocError, InputError
from geoloc.export.geotiff import load_photo
from geoloc.export.matches import read_inliers, view_path, write_match_view
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.raster import GeoRaster
from geoloc.imaging.stretch import prepare_image
from geoloc.report.quicklook import cog_quicklook, photo_drape, raster_quicklook
from geoloc.run.log import iter_records
from geoloc.run.loop import RUN_FILE
from geoloc.uav.pipeline import open_regions


@dataclasses.dataclass(frozen=True)
class Fields:
    """Where the report reads a pipeline's run: its record log and GeoJSON, and the names of the record fields
    it shows (the only place the report names them)."""

    log: str
    geojson: str
    key: str  # the item's id, also the GeoJSON property that names the item
    aligner: tuple[str, ...]  # the deciding aligner: the first of these that is set
    pair_confidence: str | None
    centre: str = "centre"
    error: str = "centre_error_m"  # where the truth is known
    status: str = "status"
    reason: str = "reason"
    inliers: str = "inliers"
    uncertainty: str = "uncertainty_m"
    export: str = "export"  # {"geotiff": path relative to the run}
    region: str = "region"
    flight: str = "flight"
    order: str = "id"  # a frame's place in its flight
    candidates: str = "candidates.jsonl"  # astronaut: one record per (query, rank), with these fields:
    rank: str = "rank"
    candidate_centre: str = "centre"
    candidate_pair_confidence: str = "pair_confidence"
    accepted: str = "accepted"  # a candidate's status when it was accepted
    footprint: str = "footprint"  # the placed photo's exterior ring (uav) or GeoJSON polygon (astronaut)
    photo: str = "image"  # the photo's file (uav; the astronaut dataset names its photos)
    smoothed: str = "smoothed"  # uav: the sequence step's {centre, radius_95_m, placed_by}
    p_correct: str = "p_correct"  # the probability the placement is right (newer astronaut runs)
    correct: str | None = None  # whether it was, where the truth is known


FIELDS = {
    "astronaut": Fields("queries.jsonl", "footprints.geojson", "query_id", ("aligner",), None, correct="success"),
    "uav": Fields("frames.jsonl", "uav.geojson", "key", ("decided_by", "aligner"), "pair_confidence"),
}
#: The item columns the page carries, in this order.
ITEM_COLUMNS = (
    "id",
    "status",
    "reason",
    "aligner",
    "inliers",
    "pair_confidence",
    "uncertainty_m",
    "error_m",
    "p_correct",
    "smoothed_radius_m",
    "placed_by",
)
COORD_DECIMALS = 6  # ~0.1 m
#: Above this many items geometries are simplified (tolerance: this fraction of each one's size).
SIMPLIFY_ABOVE, SIMPLIFY_FRACTION = 1000, 0.01
#: Above this many items these layers start switched off (the layer switcher turns them on), to open fast.
#: A match view's reference side is read at most this many px a side.
MATCH_REFERENCE_PX = 768
HIDE_ABOVE, HIDDEN_LAYERS = 2000, {"uncertainty": "uncertainty ellipses", "truth": "ground-truth centres"}


@dataclasses.dataclass(frozen=True)
class Limits:
    """How much of a run the page carries: photo quicklooks (count, side in px, smaller side past
    ``small_photos_above``), reference quicklooks (count, side)."""

    max_photos: int = 150
    photo_px: int = 256
    small_photos_above: int = 40
    small_photo_px: int = 128
    max_references: int = 60
    reference_px: int = 384
    drape_px: int = 512


def detect_pipeline(out_dir: Path) -> str:
    for pipeline, fields in FIELDS.items():
        if (out_dir / fields.log).is_file():
            return pipeline
    if (out_dir / "results.json").is_file():
        return "bench"
    raise InputError(
        "not a geoloc run folder (no queries.jsonl, frames.jsonl or results.json)",
        path=out_dir,
        hint="give the --out folder of a geoloc astronaut, uav or bench run",
    )


def _flat(points) -> list[int]:
    """A line or ring as ``[x0, y0, dx1, dy1, …]`` in integer millionths of a degree."""
    xy = np.rint(np.asarray(points, float)[:, :2] * 10**COORD_DECIMALS).astype(np.int64)
    xy[1:] = np.diff(xy, axis=0)
    return xy.ravel().tolist()


def _encode(coords, depth: int):
    """GeoJSON ``coordinates`` nested ``depth`` deep above its point lists, each point list :func:`_flat`."""
    return _flat(coords) if depth == 0 else [_encode(c, depth - 1) for c in coords]


#: Per geometry type: how deep its coordinates nest above the point lists (a Point is a list of one).
_DEPTH = {"Point": 0, "LineString": 0, "MultiLineString": 1, "Polygon": 1, "MultiPolygon": 2}


def _geometry(geom, simplify: bool) -> tuple[str, list]:
    if simplify and not isinstance(geom, (shapely.Point, shapely.MultiPoint)):
        w, s, e, n = geom.bounds
        geom = geom.simplify(SIMPLIFY_FRACTION * max(e - w, n - s), preserve_topology=True)
    if isinstance(geom, (shapely.Polygon, shapely.MultiPolygon)):
        geom = shapely.orient_polygons(geom)  # one winding for all: the page fills many in one path
    g = mapping(geom)
    if g["type"] not in _DEPTH:
        raise InputError(f"unsupported geometry {g['type']} in the run's GeoJSON")
    coords = [g["coordinates"]] if g["type"] == "Point" else g["coordinates"]
    return g["type"], _encode(coords, _DEPTH[g["type"]])


def _sample(n: int, k: int) -> list[int]:
    """``k`` indices spread evenly over ``range(n)`` (all when n ≤ k)."""
    return list(range(n)) if n <= k else sorted(set(np.linspace(0, n - 1, k).round().astype(int).tolist()))


def _item(f: Fields, r: dict) -> tuple:
    """A record's values for :data:`ITEM_COLUMNS`."""
    return (
        r[f.key],
        r[f.status],
        r.get(f.reason) or "",
        next((r[a] for a in f.aligner if r.get(a)), None),
        r.get(f.inliers),
        r.get(f.pair_confidence) if f.pair_confidence else None,
        r.get(f.uncertainty),
        r.get(f.error),
        r.get(f.p_correct),
        (r.get(f.smoothed) or {}).get("radius_95_m"),
        (r.get(f.smoothed) or {}).get("placed_by"),
    )


def _load_json(path: Path) -> dict:
    """A run's JSON file ({} when absent); an :class:`InputError` naming it when it does not parse."""
    if not path.is_file():
        return {}
    try:
        return json.loads(path.read_text())
    except ValueError as exc:
        raise InputError(
            f"not valid JSON ({exc})", path=path, hint="the run that wrote it was cut short: rerun it"
        ) from None


def _flatten(d, prefix: str = "") -> list[list[str]]:
    rows = []
    for k, v in (d or {}).items():
        if isinstance(v, dict) and v:
            rows += _flatten(v, f"{prefix}{k}.")
        else:
            rows.append([f"{prefix}{k}", json.dumps(v, ensure_ascii=False) if not isinstance(v, str) else v])
    return rows


def _fmt(v, spec: str = ".1f") -> str:
    return "–" if v is None else format(v, spec)


class _Content:
    def __init__(self, out_dir: Path, pipeline: str, limits: Limits):
        self.out_dir, self.pipeline, self.limits = out_dir, pipeline, limits
        self.fields = FIELDS.get(pipeline)
        self.items: list[tuple] = []
        self.layers: dict[tuple, dict] = {}  # (kind, geometry type, from the GeoJSON) → its features
        self.photos: list[dict] = []
        self.drapes: list[dict] = []
        self.photo_paths: dict[int, Path] = {}
        self.matches: list[dict] = []
        self.settings: dict = {}
        self.candidate_specs: dict[tuple, object] = {}  # astronaut: (query id, rank) → its candidate
        self.tiles: dict[str, GeoRaster] | None = None  # uav: the run's tiles by name, opened when first needed
        self.references: list[dict] = []
        self.tables: list[dict] = []
        self.notes: list[str] = []
        self.geojson_features = 0
        self.hidden: list[str] = []
        self.risk_coverage: dict | None = None

    def feature(self, kind: str, item: int, geom, simplify: bool, extra: bool = False, **props) -> None:
        gtype, coords = _geometry(geom, simplify)
        layer = self.layers.setdefault(
            (kind, gtype, not extra), {"kind": kind, "type": gtype, "geojson": not extra, "items": [], "coords": []}
        )
        if props:
            layer.setdefault("props", [None] * len(layer["items"]))
        if "props" in layer:
            layer["props"].append(props or None)
        layer["items"].append(item)
        layer["coords"].append(coords)

    def result(self, settings: dict, title: str) -> dict:
        items = {name: [it[j] for it in self.items] for j, name in enumerate(ITEM_COLUMNS)}
        return {
            "pipeline": self.pipeline,
            "title": title,
            "items": items,
            "features": list(self.layers.values()),
            "geojson_features": self.geojson_features,
            "photos": self.photos,
            "drapes": self.drapes,
            "matches": self.matches,
            "references": self.references,
            "tables": self.tables,
            "settings": _flatten(settings),
            "notes": self.notes,
            "hidden": self.hidden,
            **({"risk_coverage": self.risk_coverage} if self.risk_coverage else {}),
        }


def _map_run(c: _Content, references: Iterable[GeoRaster] | None) -> None:
    f = c.fields
    records = list(iter_records(c.out_dir / f.log))
    index = {str(r[f.key]): i for i, r in enumerate(records)}
    c.items = [_item(f, r) for r in records]
    simplify = len(records) > SIMPLIFY_ABOVE
    if simplify:
        c.notes.append(
            f"{len(records)} items: polygons simplified to 1 % of their size; coordinates rounded "
            f"to 1e-{COORD_DECIMALS}°"
        )
    if len(records) > HIDE_ABOVE:
        c.hidden = list(HIDDEN_LAYERS)
        c.notes.append(
            f"{len(records)} items: {' and '.join(HIDDEN_LAYERS.values())} start switched off (turn "
            f"them on in the layer switcher)"
        )
    path = c.out_dir / f.geojson
    features = json.loads(path.read_text())["features"] if path.is_file() else []
    c.geojson_features = len(features)
    for feat in features:
        props = feat["properties"]
        item = index.get(str(props.get(f.key)), -1)
        extra = {
            name: props[k]
            for name, k in (("region", f.region), ("flight", f.flight), ("frames", "frames"))
            if k in props and props["kind"] == "trajectory"
        }
        c.feature(props["kind"], item, shape(feat["geometry"]), simplify, **extra)
    if c.pipeline == "astronaut":
        _astronaut_extras(c, records, references, simplify)
    else:
        _uav_tracks(c, records)
        c.photo_paths = {i: Path(r[f.photo]) for i, r in enumerate(records) if r.get(f.photo)}
    _photos(c, records)
    _drapes(c, records)
    _match_views(c, records)
    _risk_coverage(c, records)


def _astronaut_extras(c: _Content, records: list[dict], references, simplify: bool) -> None:
    f = c.fields
    index = {r[f.key]: i for i, r in enumerate(records)}
    for i, r in enumerate(records):
        if r.get(f.centre):
            c.feature("centre", i, shapely.Point(r[f.centre]), False, extra=True)
    log = c.out_dir / f.candidates
    candidates = {(x[f.key], x[f.rank]): x for x in iter_records(log)} if log.is_file() else {}
    settings = _load_json(c.out_dir / RUN_FILE)
    specs = []
    try:
        queries = [q for q in load_dataset(settings["dataset"]).queries if q.query_id in index]
        specs = [(q.query_id, s) for q in queries for s in q.candidates]
        c.candidate_specs = {(qid, s.rank): s for qid, s in specs}
        c.photo_paths = {index[q.query_id]: Path(q.image) for q in queries if q.image}
    except (KeyError, GeolocError, OSError) as exc:
        c.notes.append(f"candidate extents and reference quicklooks left out: the dataset cannot be read ({exc})")

    def candidate(qid, rank: int, rec: dict, geom, simplify_it: bool) -> None:
        kind = "candidate_accepted" if rec[f.status] == f.accepted else "candidate_rejected"
        c.feature(
            kind,
            index[qid],
            geom,
            simplify_it,
            extra=True,
            rank=rank,
            status=rec[f.status],
            reason=rec.get(f.reason) or "",
            inliers=rec.get(f.inliers),
            pair_confidence=rec.get(f.candidate_pair_confidence),
        )

    drawn = set()
    for qid, spec in specs:
        rec = candidates.get((qid, spec.rank))
        if rec is None or spec.footprint is None:
            continue
        candidate(qid, spec.rank, rec, spec.footprint, simplify)
        drawn.add((qid, spec.rank))
    for (qid, rank), rec in candidates.items():  # no extent known: the candidate's projected centre
        if (qid, rank) not in drawn and rec.get(f.candidate_centre) and qid in index:
            candidate(qid, rank, rec, shapely.Point(rec[f.candidate_centre]), False)
    if references is None:
        references = _candidate_rasters(c, [s for _, s in specs])
    _references(c, references)


def _candidate_rasters(c: _Content, specs) -> Iterable[GeoRaster]:
    seen = set()
    for spec in specs:
        if spec.path is None or spec.path in seen:
            continue
        seen.add(spec.path)
        try:
            yield open_candidate(spec).raster
        except GeolocError:
            continue


def _uav_tracks(c: _Content, records: list[dict]) -> None:
    """Per flight, the localized centres in the GPS track's order (id, then key), and the smoothed ones."""
    f = c.fields
    for kind, point in (
        ("localized_track", lambda r: r.get(f.centre)),
        ("smoothed_track", lambda r: (r.get(f.smoothed) or {}).get("centre")),
    ):
        flights = defaultdict(list)
        for i, r in enumerate(records):
            if point(r):
                flights[(r.get(f.region, ""), r.get(f.flight, ""))].append(i)
        for (region, flight), members in sorted(flights.items()):
            members.sort(
                key=lambda i: (records[i].get(f.order) is None, records[i].get(f.order) or 0, records[i][f.key])
            )
            if len(members) >= 2:
                c.feature(
                    kind,
                    -1,
                    shapely.LineString([point(records[i]) for i in members]),
                    False,
                    extra=True,
                    region=region,
                    flight=flight,
                    frames=len(members),
                )


def _corners(c: _Content, r: dict) -> list | None:
    """Where a placed photo's outer corners TL, TR, BR, BL lie (lon/lat): from its kept evidence
    (``OUT/matches``), else, for a UAV frame, from its record's homography on its tile."""
    doc = read_inliers(c.out_dir, r[c.fields.key])
    if doc and doc.get("corners_lonlat"):
        return doc["corners_lonlat"]
    tile = _reference_raster(c, r) if c.pipeline == "uav" and r.get("H_crop") and r.get("frame_size") else None
    if tile is None:
        return None
    px = project_points(np.reshape(r["H_crop"], (3, 3)), image_corners(*r["frame_size"])) + r["crop"][:2]
    return np.column_stack(tile.pixel_to_lonlat(px[:, 0], px[:, 1])).tolist()


def _drapes(c: _Content, records: list[dict]) -> None:
    """Each localized photo warped onto the map along its homography (a Leaflet image overlay), from its own file:
    with or without exports. A weak placement is not draped: its footprint is drawn, but its pixels would look
    as convincing as a right one's."""
    placed = [
        i
        for i, r in enumerate(records)
        if r.get("status") == "localized" and r.get(c.fields.footprint) and i in c.photo_paths
    ]
    lim = c.limits
    px = lim.drape_px if len(placed) <= lim.small_photos_above else lim.photo_px
    chosen = [placed[j] for j in _sample(len(placed), lim.max_photos)]
    failed = []
    for i in chosen:
        try:
            corners = _corners(c, records[i])
            q = photo_drape(c.photo_paths[i], corners, px) if corners else None
        except (GeolocError, OSError) as exc:
            failed.append(f"{records[i][c.fields.key]}: {exc}")
            continue
        if q is not None:
            c.drapes.append({"i": i, "url": q["url"], "bounds": q["bounds"]})
    if failed:
        c.notes.append(f"{len(failed)} photo(s) not draped (first: {failed[0]})")
    if len(chosen) < len(placed):
        c.notes.append(f"draped photos: {len(chosen)} of {len(placed)} placed photos, evenly sampled")


def _reference_raster(c: _Content, r: dict, rank: int | None = None) -> GeoRaster | None:
    """The reference an item was placed on: a UAV frame's tile, an astronaut query's deciding candidate (or
    candidate ``rank``: a rejected query's best attempt)."""
    if c.pipeline == "astronaut":
        spec = c.candidate_specs.get((r[c.fields.key], r.get(c.fields.rank) if rank is None else rank))
        return open_candidate(spec).raster if spec is not None else None
    if c.tiles is None:
        s = c.settings
        opened = open_regions(s["data"], s.get("regions"), s.get("tile_table")) if s.get("data") else None
        c.tiles = {t.name: t.raster for region in opened.regions for t in region.tiles.tiles} if opened else {}
    return c.tiles.get(r.get("tile"))


def _match_view(c: _Content, i: int, r: dict) -> dict | None:
    """Draw item ``i``'s match view from its inlier sample: ``{"i", "href" (relative to the run), "inliers"}``
    (None: no sample)."""
    doc = read_inliers(c.out_dir, r[c.fields.key])
    raster = _reference_raster(c, r, doc.get("candidate_rank")) if doc else None
    if raster is None or not doc["query_px"]:
        return None
    lonlat = np.vstack([np.asarray(doc["reference_lonlat"], float), np.asarray(doc["corners_lonlat"], float)])
    u, v = raster.lonlat_to_pixel(lonlat[:, 0], lonlat[:, 1])
    pad = 0.1 * max(np.ptp(u), np.ptp(v))
    col, row = max(0, int(np.floor(u.min() - pad))), max(0, int(np.floor(v.min() - pad)))
    w = min(raster.width, int(np.ceil(u.max() + pad)) + 1) - col
    h = min(raster.height, int(np.ceil(v.max() + pad)) + 1) - row
    if w < 2 or h < 2:
        return None
    scale = min(1.0, MATCH_REFERENCE_PX / max(w, h))
    shape = (max(1, round(h * scale)), max(1, round(w * scale)))
    ref = prepare_image(raster.read((col, row, w, h), out_shape=shape, resampling="average"), nodata=raster.nodata)
    n = len(doc["query_px"])
    ref_px = np.column_stack([(u[:n] + 0.5 - col) * shape[1] / w - 0.5, (v[:n] + 0.5 - row) * shape[0] / h - 0.5])
    path = view_path(c.out_dir, r[c.fields.key])
    write_match_view(path, load_photo(c.photo_paths[i]).image, ref.image, doc["query_px"], ref_px)
    view = {"i": i, "href": path.relative_to(c.out_dir).as_posix(), "inliers": doc["inliers"]}
    return view if r.get("status") == "localized" else {**view, "rejected": True}


def _match_views(c: _Content, records: list[dict]) -> None:
    """The match view of every draped item that kept its inliers (``OUT/matches``), linked from its popup, and of
    the items not localized, their best rejected attempt (as many as draped photos at most, evenly sampled)."""
    failed = []
    rejected = [i for i, r in enumerate(records) if r.get("status") != "localized" and i in c.photo_paths]
    shown = [d["i"] for d in c.drapes] + [rejected[j] for j in _sample(len(rejected), c.limits.max_photos)]
    for i in shown:
        r = records[i]
        try:
            view = _match_view(c, i, r)
        except (GeolocError, OSError) as exc:
            failed.append(f"{r[c.fields.key]}: {exc}")
            continue
        if view is not None:
            c.matches.append(view)
    if failed:
        c.notes.append(f"{len(failed)} match view(s) not drawn (first: {failed[0]})")


def _risk_coverage(c: _Content, records: list[dict]) -> None:
    """Where records carry ``p_correct`` and the truth is known: accepting items by decreasing ``p_correct``,
    the error rate among those accepted against the fraction accepted."""
    f = c.fields
    if f.correct is None:
        return
    known = [
        (r[f.p_correct], bool(r[f.correct]))
        for r in records
        if r.get(f.p_correct) is not None and r.get(f.correct) is not None
    ]
    if not known:
        return
    known.sort(key=lambda pk: -pk[0])
    wrong = np.cumsum([not ok for _, ok in known])
    n = np.arange(1, len(known) + 1)
    c.risk_coverage = {"coverage": (n / len(known)).tolist(), "risk": (wrong / n).tolist(), "n": len(known)}


def _photos(c: _Content, records: list[dict]) -> None:
    def cog(r: dict) -> str | None:
        return (r.get(c.fields.export) or {}).get("geotiff")

    exported = [i for i, r in enumerate(records) if cog(r)]
    lim = c.limits
    px = lim.photo_px if len(exported) <= lim.small_photos_above else lim.small_photo_px
    chosen = [exported[j] for j in _sample(len(exported), lim.max_photos)]
    for i in chosen:
        q = cog_quicklook(c.out_dir / cog(records[i]), px)
        if q is not None:
            c.photos.append({"i": i, "url": q["url"], "bounds": q["bounds"]})
    if len(chosen) < len(exported):
        c.notes.append(f"photo quicklooks: {len(chosen)} of {len(exported)} exported photos, evenly sampled")
    if exported and px < lim.photo_px:
        c.notes.append(f"photo quicklooks at {px} px")


def _references(c: _Content, rasters: Iterable[GeoRaster]) -> None:
    rasters = list(rasters)
    chosen = _sample(len(rasters), c.limits.max_references)
    for j in chosen:
        try:
            q = raster_quicklook(rasters[j], c.limits.reference_px)
        except (GeolocError, OSError) as exc:
            c.notes.append(f"reference {rasters[j].name}: no quicklook ({exc})")
            continue
        if q is not None:
            c.references.append({"name": Path(rasters[j].name).name, "url": q["url"], "bounds": q["bounds"]})
    if len(chosen) < len(rasters):
        c.notes.append(f"reference quicklooks: {len(chosen)} of {len(rasters)} tiles, evenly sampled")


def _uav_rasters(settings: dict) -> list[GeoRaster]:
    opened = open_regions(settings["data"], settings.get("regions"), settings.get("tile_table"))
    return [t.raster for region in opened.regions for t in region.tiles.tiles]


def _astronaut_tables(c: _Content, summary: dict) -> None:
    if summary.get("subsets"):
        c.tables.append(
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
        c.tables.append(
            {
                "title": "Queries by status",
                "columns": ["status", "queries"],
                "rows": [[k, str(v)] for k, v in sorted(summary["query_status"].items())],
            }
        )


def _uav_tables(c: _Content, summary: dict) -> None:
    regions = summary.get("regions") or {}
    if not regions:
        return
    rows = [
        ("frames", lambda s: str(s["frames"])),
        ("valid alignments", lambda s: f"{s['valid']} ({_fmt(s['valid_rate'])} % of attempted)"),
        ("median centre error (m)", lambda s: _fmt(s["centre_error"]["median_m"], ".2f")),
        ("median GPS error (m)", lambda s: _fmt(s["gps_error"]["median_m"], ".2f")),
        ("median correspondences", lambda s: _fmt(s["median_correspondences"], ".0f")),
        ("by status", lambda s: ", ".join(f"{k} {v}" for k, v in s["status"].items())),
    ]
    thresholds = sorted({k for s in regions.values() for k in s.get("accuracy_pct", {})}, key=float)
    rows[3:3] = [(f"centre within {t} m (%)", lambda s, t=t: _fmt(s["accuracy_pct"].get(t))) for t in thresholds]
    c.tables.append(
        {
            "title": "Valid-alignment rate and centre error",
            "columns": ["metric", *regions],
            "rows": [[label, *[fn(s) for s in regions.values()]] for label, fn in rows],
        }
    )


def _bench_tables(c: _Content, summary: dict) -> None:
    th = summary.get("thresholds", [])
    c.tables.append(
        {
            "title": "Dense registration (PCK %, AUC, matcher ms)",
            "columns": ["method", *[f"PCK@{t:g}" for t in th], "AUC", "ms", "failed"],
            "rows": [
                [
                    name,
                    *[_fmt(v) for v in m["pck"].values()],
                    _fmt(m["auc"]),
                    _fmt(m["ms"]),
                    f"{m['failed']}/{m['pairs']}",
                ]
                for name, m in summary["methods"].items()
            ],
        }
    )


def collect(out_dir: str | Path, references: Iterable[GeoRaster] | None = None, limits: Limits = Limits()) -> dict:
    """The report's content for the run in ``out_dir``. ``references``: the reference rasters to show as the
    basemap (default: found through the run's settings; none when they cannot be read)."""
    out_dir = Path(out_dir)
    pipeline = detect_pipeline(out_dir)
    c = _Content(out_dir, pipeline, limits)
    if pipeline == "bench":
        summary = _load_json(out_dir / "results.json")
        _bench_tables(c, summary)
        settings = {k: summary.get(k) for k in ("data", "split", "n_pairs", "config", "aligner_options")}
        result = c.result(settings, f"geoloc bench — {summary.get('split', '')} split, {summary.get('n_pairs')} pairs")
        result["pck"] = {
            "thresholds": summary.get("curve_thresholds", []),
            "methods": {k: {"curve": m["curve"], "auc": m["auc"]} for k, m in summary["methods"].items()},
        }
        return result
    settings = _load_json(out_dir / RUN_FILE)
    summary = _load_json(out_dir / "summary.json")
    if pipeline == "uav" and references is None:
        try:
            references = _uav_rasters(settings) if settings.get("data") else []
        except (GeolocError, OSError) as exc:
            c.notes.append(f"reference quicklooks left out: the tiles cannot be read ({exc})")
            references = []
        if not settings.get("data"):
            c.notes.append("reference quicklooks left out: the run's settings name no dataset")
    c.settings = settings
    _map_run(c, references)
    if pipeline == "uav":
        _references(c, references)
        _uav_tables(c, summary)
    else:
        _astronaut_tables(c, summary)
    aligner = settings.get("aligner", "")
    return c.result(settings, f"geoloc {pipeline} — {out_dir.name} ({len(c.items)} items, {aligner})")
