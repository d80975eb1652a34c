"""STAC metadata of a run's exports (pystac): one Item per exported photo, one Collection per run.

``OUT/stac/collection.json`` links ``OUT/stac/items/<key>.json``; every href, links and assets alike, is
relative, so the run folder can be moved or served as it is. Each Item has the footprint as geometry, the
projection extension read from its COG, the COG, GCP VRT, QGIS points and original photo as assets, and the
toolkit's own fields under ``geoloc:``. The folder is rebuilt whole (written beside, then swapped in), so it
never mixes two runs. Layout: data_specs/stac.md.
"""

from __future__ import annotations

import datetime as dt
import os
import re
import shutil
from pathlib import Path
from typing import Iterable
from xml.etree import ElementTree

import piexif
import pystac
import rasterio
from pystac.extensions.projection import ProjectionExtension
from shapely.geometry import mapping, shape

from geoloc.georef.geojson import BBoxUnion
from geoloc.run.atomicio import atomic_folder
from geoloc.run.pipelines import PipelineSpec, pipeline_spec

FOLDER = "stac"
#: Record fields published as ``geoloc:<field>`` (absent fields are left out).
PROPERTIES = (
    "status",
    "reason_code",
    "reason",
    "aligner",
    "decided_by",
    "inliers",
    "inlier_ratio",
    "pair_confidence",
    "uncertainty_m",
    "centre_error_m",
    "region",
    "flight",
    "rank",
)
ASSETS = {
    "geotiff": ("data", pystac.MediaType.COG, ["data"], "photo placed on the map (Cloud-Optimized GeoTIFF)"),
    "vrt": ("gcps", pystac.MediaType.XML, ["metadata"], "original photo with its GCPs (GDAL VRT)"),
    "points": ("qgis-points", pystac.MediaType.TEXT, ["metadata"], "GCPs for the QGIS georeferencer"),
}

_NAME_TIME = re.compile(r"(?<!\d)((?:19|20)\d{2})-?(\d{2})-?(\d{2})(?:[T_ -]?(\d{2})[-:_]?(\d{2})[-:_]?(\d{2}))?(?!\d)")


def exif_datetime(path: str | os.PathLike) -> dt.datetime | None:
    """``DateTimeOriginal`` (else ``DateTime``) of a JPEG/TIFF photo, with its EXIF offset when it has one, else
    taken as UTC; None when the file has no readable EXIF time."""
    try:
        exif = piexif.load(str(path))
    except Exception:  # not a JPEG/TIFF, no EXIF block, or a damaged one
        return None
    sub, zeroth = exif.get("Exif", {}), exif.get("0th", {})
    for raw, offset in (
        (sub.get(piexif.ExifIFD.DateTimeOriginal), sub.get(piexif.ExifIFD.OffsetTimeOriginal)),
        (zeroth.get(piexif.ImageIFD.DateTime), sub.get(piexif.ExifIFD.OffsetTime)),
    ):
        if not raw:
            continue
        text = raw.decode("ascii", "replace").strip("\x00 ")
        try:
            when = dt.datetime.strptime(text, "%Y:%m:%d %H:%M:%S")
        except ValueError:
            continue
        tz = dt.timezone.utc
        if offset and re.fullmatch(rb"[+-]\d{2}:\d{2}", offset.strip(b"\x00 ")):
            tz = dt.datetime.strptime(offset.strip(b"\x00 ").decode(), "%z").tzinfo
        return when.replace(tzinfo=tz)
    return None


def name_datetime(name: str) -> dt.datetime | None:
    """A date (and time) written in a file name, ``YYYYMMDD[_HHMMSS]`` or ``YYYY-MM-DD[THH:MM:SS]``, as UTC."""
    for m in _NAME_TIME.finditer(name):
        parts = [int(p) for p in m.groups() if p is not None]
        try:
            return dt.datetime(*parts, tzinfo=dt.timezone.utc)
        except ValueError:
            continue
    return None


def capture_time(photo: str | os.PathLike | None, earliest: dt.datetime, logged: str | None = None) -> dict:
    """The Item's time fields: ``datetime`` from the photo's EXIF, the flight log (``logged``, ISO 8601: the
    record's ``time``) or the file name, else null with the range it must lie in: ``earliest`` to the photo
    file's modification time (the photo existed then)."""
    when = exif_datetime(photo) if photo is not None else None
    if when is None and logged:
        when = dt.datetime.fromisoformat(logged)
    if when is None and photo is not None:
        when = name_datetime(Path(photo).name)
    if when is not None:
        return {"datetime": when, "start_datetime": None, "end_datetime": None}
    end = dt.datetime.now(dt.timezone.utc)
    if photo is not None and Path(photo).exists():
        end = dt.datetime.fromtimestamp(Path(photo).stat().st_mtime, dt.timezone.utc)
    return {"datetime": None, "start_datetime": min(earliest, end), "end_datetime": end}


def vrt_source(vrt: Path) -> Path | None:
    """The photo file a GCP VRT reads (its first ``SourceFilename``), or None when it names none."""
    node = ElementTree.parse(vrt).find(".//SourceFilename")
    if node is None or not node.text:
        return None
    return vrt.parent / node.text if node.get("relativeToVRT") == "1" else Path(node.text)


def _footprint(record: dict):
    return shape(record["footprint"])


def _rel(target: Path, start: Path) -> str:
    return Path(os.path.relpath(target, start)).as_posix()


def stac_item(record: dict, out_dir: Path, item_dir: Path, key_field: str, earliest: dt.datetime) -> pystac.Item:
    """The Item of one exported record (its ``export`` holds paths relative to ``out_dir``), to be written in
    ``item_dir``: its self href is set first, as pystac re-bases relative asset hrefs when it changes."""
    files = {k: out_dir / v for k, v in record["export"].items() if k in ASSETS}
    photo = vrt_source(files["vrt"]) if "vrt" in files else None
    geometry = _footprint(record)
    times = capture_time(photo, earliest, record.get("time"))
    properties = {f"geoloc:{k}": record[k] for k in PROPERTIES if record.get(k) is not None}
    properties["geoloc:item"] = str(record[key_field])
    item = pystac.Item(
        id=files["geotiff"].stem,
        geometry=mapping(geometry),
        bbox=list(geometry.bounds),
        datetime=times["datetime"],
        start_datetime=times["start_datetime"],
        end_datetime=times["end_datetime"],
        properties=properties,
    )
    item.set_self_href(str(item_dir / f"{item.id}.json"))
    with rasterio.open(files["geotiff"]) as cog:
        epsg = cog.crs.to_epsg()
        proj = ProjectionExtension.ext(item, add_if_missing=True)
        proj.apply(
            code=f"EPSG:{epsg}" if epsg else None,
            wkt2=None if epsg else cog.crs.to_wkt(),
            shape=[cog.height, cog.width],
            transform=list(cog.transform)[:6],
            bbox=list(cog.bounds),
        )
    for kind, path in files.items():
        key, media, roles, title = ASSETS[kind]
        item.add_asset(key, pystac.Asset(_rel(path, item_dir), title=title, media_type=media, roles=roles))
    if photo is not None and photo.exists():
        media = pystac.MediaType.JPEG if photo.suffix.lower() in (".jpg", ".jpeg") else None
        item.add_asset(
            "original",
            pystac.Asset(_rel(photo, item_dir), title="the photo as it was given", media_type=media, roles=["source"]),
        )
    return item


def write_run_stac(
    out_dir: str | os.PathLike, records: Iterable[dict], pipeline: str, title: str | None = None
) -> Path | None:
    """Write ``out_dir/stac/`` for the exported records of a run of ``pipeline`` (a registered pipeline's name,
    :mod:`geoloc.run.pipelines`: the record field naming an item and the earliest capture time are its); returns
    the Collection's path, or None (and no folder) when nothing was exported."""
    out_dir = Path(out_dir)
    spec = pipeline_spec(pipeline)
    final = out_dir / FOLDER
    records = [r for r in records if (r.get("export") or {}).get("geotiff") and r.get("footprint")]
    if not records:
        shutil.rmtree(final, ignore_errors=True)
        return None
    with atomic_folder(final) as staging:
        _write_collection(staging, records, out_dir, spec, title)
    return final / "collection.json"


def _write_collection(staging: Path, records: list[dict], out_dir: Path, spec: PipelineSpec, title: str | None) -> None:
    pipeline = spec.name
    items = [stac_item(r, out_dir, staging / "items", spec.key, spec.earliest) for r in records]
    box = BBoxUnion()
    for item in items:
        box.add(item.bbox)
    starts = [i.datetime or i.common_metadata.start_datetime for i in items]
    ends = [i.datetime or i.common_metadata.end_datetime for i in items]
    collection = pystac.Collection(
        id=f"geoloc-{pipeline}-{out_dir.resolve().name}",
        title=title or f"geoloc {pipeline} run {out_dir.name}",
        description=f"Photos placed on the map by geoloc {pipeline}: one Item per exported COG.",
        extent=pystac.Extent(pystac.SpatialExtent([box.result()]), pystac.TemporalExtent([[min(starts), max(ends)]])),
        license="other",
    )
    for item in items:
        collection.add_item(item)
    collection.set_self_href(str(staging / "collection.json"))
    collection.save(pystac.CatalogType.SELF_CONTAINED)
