"""One localized item's deliverables in a run's ``exports/`` folder, named after the item's key.

``--export geotiff`` writes, per localized photo or frame, ``<key>.tif`` (the COG), and where the photo is a
file, ``<key>.vrt`` (the original photo with its GCPs) and ``<key>.points`` (QGIS). Each file is complete or
absent (atomic renames): with ``resume`` an item whose files all exist is not exported again, an item whose
export could not be written (a full disk) is not finished, so the resumed run redoes it, and a run
killed mid-export leaves only hidden temporaries, which the resumed run clears (:mod:`geoloc.run.loop`). A
placement that cannot give a raster (degenerate homography, horizon, antimeridian) yields no files and one
reason; it never stops the run.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from geoloc.config.frozen import FrozenConfig
from geoloc.errors import ConfigError, GeolocError
from geoloc.export.gcps import MAX_GCPS, gcps_from_inliers, write_qgis_points, write_vrt
from geoloc.export.geotiff import load_photo, write_geotiff
from geoloc.export.placement import Placement
from geoloc.georef.crs import as_crs
from geoloc.run.safepath import safe_stem

FORMATS = ("geotiff",)
FOLDER = "exports"


def export_failed(record: dict) -> str:
    """Why ``record``'s exports could not be written ("" when they were): its item is not finished, a resumed run
    redoes it (a run loop's ``Job.unfinished``)."""
    export = record.get("export")
    if isinstance(export, dict) and export.get("failed") is True:
        return f"exports not written: {export.get('error', '')}".rstrip(": ")
    return ""


def parse_formats(spec) -> tuple[str, ...]:
    """``"geotiff"``, ``"none"``/``""``/None, a comma list or a sequence → the formats, validated."""
    if spec is None:
        return ()
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    formats = tuple(dict.fromkeys(s.strip().lower() for s in items if s.strip() and s.strip().lower() != "none"))
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ConfigError(f"unknown export format {', '.join(unknown)}", hint=f"choose from {', '.join(FORMATS)}")
    return formats


@dataclasses.dataclass(frozen=True)
class ExportSettings(FrozenConfig):
    """``formats``: what to write (``geotiff``: COG + GCP VRT + QGIS points); ``crs``: target CRS (default the
    reference's); ``resolution``: output pixel size in the target CRS's units (default the photo's own ground
    sampling); ``max_gcps``: GCPs kept per photo."""

    formats: tuple[str, ...] | str = ()  # a comma list is split (see parse_formats)
    crs: str | None = None
    resolution: float | None = None
    max_gcps: int = MAX_GCPS

    def __post_init__(self):
        object.__setattr__(self, "formats", parse_formats(self.formats))
        if self.crs is not None:
            try:
                as_crs(self.crs)
            except Exception as exc:  # pyproj raises CRSError for anything it cannot parse
                raise ConfigError(
                    f"export crs {self.crs!r} is not a CRS: {exc}",
                    hint="give an EPSG code such as EPSG:32633 or EPSG:3857",
                ) from None
        if self.resolution is not None and not self.resolution > 0:
            raise ConfigError(f"export resolution must be positive, got {self.resolution}")
        if self.max_gcps < 3:
            raise ConfigError(f"max_gcps must be ≥ 3, got {self.max_gcps}")

    @property
    def enabled(self) -> bool:
        return bool(self.formats)


@dataclasses.dataclass(frozen=True)
class Exporter:
    """Writes items' exports under ``folder`` (a run's ``exports/``); picklable, so Dask workers use it too."""

    folder: Path
    settings: ExportSettings
    resume: bool = False

    @classmethod
    def for_run(cls, out_dir, settings: ExportSettings | None, resume: bool = False) -> "Exporter | None":
        """The exporter of a run into ``out_dir`` (None when nothing is to be exported)."""
        if settings is None or not settings.enabled:
            return None
        return cls(Path(out_dir) / FOLDER, settings, resume)

    def prepare(self) -> None:
        """Create the folder."""
        self.folder.mkdir(parents=True, exist_ok=True)

    def paths(self, key: str) -> dict[str, Path]:
        stem = safe_stem(key)
        return {
            "geotiff": self.folder / f"{stem}.tif",
            "vrt": self.folder / f"{stem}.vrt",
            "points": self.folder / f"{stem}.points",
        }

    def export(
        self,
        key: str,
        photo,
        H,
        ref_transform,
        ref_crs,
        inliers_query,
        inliers_ref,
        *,
        photo_path: str | os.PathLike | None = None,
        tags: dict | None = None,
    ) -> dict:
        """Export one item; returns the record's ``export`` field: ``{"geotiff": path, "vrt": …, "points": …}``
        (paths relative to the run folder), with ``"skipped": true`` when resumed files were kept,
        ``{"error": reason}`` when no raster can be made, or ``{"error": reason, "failed": true}`` when writing
        failed (a full disk, a GDAL error): then the item is not finished (:func:`export_failed`).

        ``photo``: the pixels ``H`` was estimated on (array or path), ``H``: their keypoints → reference
        keypoints; ``inliers_*`` (N, 2): the fit's inlier correspondences; ``photo_path``: the photo's file, for
        the VRT (default ``photo`` when it is a path).
        """
        paths = self.paths(key)
        if photo_path is None and isinstance(photo, (str, os.PathLike)):
            photo_path = photo
        wanted = ["geotiff"] + (["vrt", "points"] if photo_path is not None else [])
        done = {k: str(paths[k].relative_to(self.folder.parent)) for k in wanted}
        if self.resume and all(paths[k].is_file() for k in wanted):
            return {**done, "skipped": True}
        try:
            prep = load_photo(photo)
            placement = Placement.create(
                H, prep.size, ref_transform, ref_crs, self.settings.crs, self.settings.resolution
            )
            write_geotiff(prep, placement, paths["geotiff"], tags={"item": str(key), **(tags or {})})
            if photo_path is not None:
                gcps = gcps_from_inliers(
                    placement.H, inliers_query, inliers_ref, prep.size, ref_transform, ref_crs, self.settings.max_gcps
                )
                write_vrt(photo_path, gcps, paths["vrt"])
                write_qgis_points(gcps, paths["points"])
        except GeolocError as exc:
            return {"error": exc.message}
        except Exception as exc:  # a GDAL or disk failure on one item must not end the run; resume redoes it
            return {"error": f"{type(exc).__name__}: {exc}", "failed": True}
        return done
