"""A run folder read into the report's content: items, map features, image overlays, tables and settings.

The pipeline is told by the record log the run wrote (each pipeline's :class:`~geoloc.run.pipelines.PipelineSpec`
names it) or by ``results.json`` (bench). Map features are the run's own GeoJSON features, one each (so the page
draws as many as the file holds), plus what the GeoJSON does not carry, from the pipeline's report view (the
astronaut centres and candidates, the UAV tracks). Large runs are thinned to stay small and fast; every thinning
is listed in ``notes`` and shown on the page.

The content is compact, for large runs to load fast: items as columns, features grouped by kind (a *layer* of
the page) with their coordinates in integer millionths of a degree, each line or ring flat and delta-coded.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Iterable

import numpy as np
import shapely
from shapely.geometry import mapping, shape

import geoloc.astronaut.pipeline_spec  # noqa: F401  (registers the pipeline: the report shows its runs)
import geoloc.uav.pipeline_spec  # noqa: F401
from geoloc.errors import GeolocError, InputError
from geoloc.export.geotiff import load_photo
from geoloc.export.matches import read_inliers, view_path, write_match_view
from geoloc.georef.raster import GeoRaster
from geoloc.imaging.stretch import prepare_image
from geoloc.localization.record import Status
from geoloc.report.quicklook import cog_quicklook, photo_drape, raster_quicklook
from geoloc.run.log import iter_records
from geoloc.run.loop import RUN_FILE
from geoloc.run.pipelines import PipelineSpec, ReportView, find_pipeline, pipeline_spec, registered
from geoloc.tables import number_cell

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
    spec = find_pipeline(out_dir)
    if spec is not None:
        return spec.name
    if (out_dir / "results.json").is_file():
        return "bench"
    logs = ", ".join(s.log for s in registered())
    raise InputError(
        f"not a geoloc run folder (no {logs} or results.json)",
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


def _item(spec: PipelineSpec, r: dict) -> tuple:
    """A record's values for :data:`ITEM_COLUMNS`."""
    return (
        r[spec.key],
        r["status"],
        r.get("reason") or "",
        next((r[a] for a in spec.aligner if r.get(a)), None),
        r.get("inliers"),
        r.get(spec.pair_confidence) if spec.pair_confidence else None,
        r.get("uncertainty_m"),
        r.get("centre_error_m"),
        r.get("p_correct"),
        (r.get("smoothed") or {}).get("radius_95_m"),
        (r.get("smoothed") or {}).get("placed_by"),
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


class _Content:
    def __init__(self, out_dir: Path, pipeline: str, limits: Limits):
        self.out_dir, self.pipeline, self.limits = out_dir, pipeline, limits
        self.spec = pipeline_spec(pipeline) if pipeline != "bench" else None
        self.view: ReportView | None = None  # the pipeline's reading of the run
        self.items: list[tuple] = []
        self.layers: dict[tuple, dict] = {}  # (kind, geometry type, from the GeoJSON) → its features
        self.photos: list[dict] = []
        self.drapes: list[dict] = []
        self.matches: list[dict] = []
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


def _map_run(c: _Content, records: list[dict]) -> None:
    spec = c.spec
    index = {str(r[spec.key]): i for i, r in enumerate(records)}
    c.items = [_item(spec, r) for r in records]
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
    path = c.out_dir / spec.geojson
    features = json.loads(path.read_text())["features"] if path.is_file() else []
    c.geojson_features = len(features)
    for feat in features:
        props = feat["properties"]
        item = index.get(str(props.get(spec.key)), -1)
        extra = {k: props[k] for k in spec.feature_properties.get(props["kind"], ()) if k in props}
        c.feature(props["kind"], item, shape(feat["geometry"]), simplify, **extra)
    for kind, item, geom, simplify_it, props in c.view.features(simplify):
        c.feature(kind, item, geom, simplify_it, extra=True, **props)
    _photos(c, records)
    _drapes(c, records)
    _match_views(c, records)
    _risk_coverage(c, records)


def _corners(c: _Content, r: dict) -> list | None:
    """Where a placed photo's outer corners TL, TR, BR, BL lie (lon/lat): from its kept evidence
    (``OUT/matches``), else from its record, as its pipeline tells."""
    doc = read_inliers(c.out_dir, r[c.spec.key])
    if doc and doc.get("corners_lonlat"):
        return doc["corners_lonlat"]
    return c.view.corners(r)


def _drapes(c: _Content, records: list[dict]) -> None:
    """Each localized photo warped onto the map along its homography (a Leaflet image overlay), from its own file:
    with or without exports. A weak placement is not draped: its footprint is drawn, but its pixels would look
    as convincing as a right one's."""
    placed = [
        i
        for i, r in enumerate(records)
        if r.get("status") == Status.LOCALIZED and r.get("footprint") and i in c.view.photos
    ]
    lim = c.limits
    px = lim.drape_px if len(placed) <= lim.small_photos_above else lim.photo_px
    chosen = [placed[j] for j in _sample(len(placed), lim.max_photos)]
    failed = []
    for i in chosen:
        try:
            corners = _corners(c, records[i])
            q = photo_drape(c.view.photos[i], corners, px) if corners else None
        except (GeolocError, OSError) as exc:
            failed.append(f"{records[i][c.spec.key]}: {exc}")
            continue
        if q is not None:
            c.drapes.append({"i": i, "url": q["url"], "bounds": q["bounds"]})
    if failed:
        c.notes.append(f"{len(failed)} photo(s) not draped (first: {failed[0]})")
    if len(chosen) < len(placed):
        c.notes.append(f"draped photos: {len(chosen)} of {len(placed)} placed photos, evenly sampled")


def _match_view(c: _Content, i: int, r: dict) -> dict | None:
    """Draw item ``i``'s match view from its inlier sample: ``{"i", "href" (relative to the run), "inliers"}``
    (None: no sample)."""
    doc = read_inliers(c.out_dir, r[c.spec.key])
    raster = c.view.reference(r, doc.get("candidate_rank")) if doc else None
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
    path = view_path(c.out_dir, r[c.spec.key])
    write_match_view(path, load_photo(c.view.photos[i]).image, ref.image, doc["query_px"], ref_px)
    view = {"i": i, "href": path.relative_to(c.out_dir).as_posix(), "inliers": doc["inliers"]}
    return view if r.get("status") == Status.LOCALIZED else {**view, "rejected": True}


def _match_views(c: _Content, records: list[dict]) -> None:
    """The match view of every draped item that kept its inliers (``OUT/matches``), linked from its popup, and of
    the items not localized, their best rejected attempt (as many as draped photos at most, evenly sampled)."""
    failed = []
    rejected = [i for i, r in enumerate(records) if r.get("status") != Status.LOCALIZED and i in c.view.photos]
    shown = [d["i"] for d in c.drapes] + [rejected[j] for j in _sample(len(rejected), c.limits.max_photos)]
    for i in shown:
        r = records[i]
        try:
            view = _match_view(c, i, r)
        except (GeolocError, OSError) as exc:
            failed.append(f"{r[c.spec.key]}: {exc}")
            continue
        if view is not None:
            c.matches.append(view)
    if failed:
        c.notes.append(f"{len(failed)} match view(s) not drawn (first: {failed[0]})")


def _risk_coverage(c: _Content, records: list[dict]) -> None:
    """Where records carry ``p_correct`` and the truth is known: accepting items by decreasing ``p_correct``,
    the error rate among those accepted against the fraction accepted."""
    correct = c.spec.correct
    if correct is None:
        return
    known = [
        (r["p_correct"], bool(r[correct]))
        for r in records
        if r.get("p_correct") is not None and r.get(correct) is not None
    ]
    if not known:
        return
    known.sort(key=lambda pk: -pk[0])
    wrong = np.cumsum([not ok for _, ok in known])
    n = np.arange(1, len(known) + 1)
    c.risk_coverage = {"coverage": (n / len(known)).tolist(), "risk": (wrong / n).tolist(), "n": len(known)}


def _photos(c: _Content, records: list[dict]) -> None:
    def cog(r: dict) -> str | None:
        return (r.get("export") or {}).get("geotiff")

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


def _bench_tables(c: _Content, summary: dict) -> None:
    th = summary.get("thresholds", [])
    c.tables.append(
        {
            "title": "Dense registration (PCK %, AUC, matcher ms)",
            "columns": ["method", *[f"PCK@{t:g}" for t in th], "AUC", "ms", "failed"],
            "rows": [
                [
                    name,
                    *[number_cell(v) for v in m["pck"].values()],
                    number_cell(m["auc"]),
                    number_cell(m["ms"]),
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
    spec = c.spec
    settings = _load_json(out_dir / RUN_FILE)
    summary = _load_json(out_dir / spec.summary)
    records = list(iter_records(out_dir / spec.log))
    c.view = spec.report_view(out_dir, settings, records, c.notes.append)
    if references is None:
        references = c.view.references()
    _map_run(c, records)
    _references(c, references)
    c.tables += spec.summary_tables(summary)
    aligner = settings.get("aligner", "")
    return c.result(settings, f"geoloc {pipeline} — {out_dir.name} ({len(c.items)} items, {aligner})")
