"""One query aligned to one reference, as ``geoloc align`` runs it: both read with :meth:`GeoRaster.open` (any
GDAL raster: GeoTIFF, JP2, PNG/JPG with a world file) and made 8-bit by :func:`prepare_image`, the localization
core with the ``align`` preset's settings (:class:`AlignProtocol`, ``pipelines/align.toml``), and, when the
reference is georeferenced, the query footprint as a GeoJSON Feature (properties: data_specs/footprints.md).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from geoloc.aligners.registry import config_class
from geoloc.config.protocol import PipelineProtocol
from geoloc.errors import AlignerUnavailableError, DegenerateGeometryError
from geoloc.export.item import Exporter, ExportSettings
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.footprint import densify_ring
from geoloc.georef.geojson import footprint_feature
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image
from geoloc.localization import AlignerChain, localize
from geoloc.localization.acceptance import AcceptancePolicy
from geoloc.localization.core import Expectation
from geoloc.localization.record import SCHEMA_VERSION, PlacedFit, placed_fields
from geoloc.plotting import draw_matches, write_png

#: The footprint's properties, from the result.
FOOTPRINT_PROPERTIES = (
    "query",
    "reference",
    "aligner",
    "cascade",
    "rotation_deg",
    "scale",
    "method",
    "threshold",
    "matches",
    "inliers",
    "inlier_ratio",
    "homography",
    "uncertainty_m",
    "uncertainty_corners_m",
)


@dataclasses.dataclass(frozen=True)
class AlignProtocol(PipelineProtocol):
    """``geoloc align``'s preset: the shared sections (aligner, ``[match]``, ``[acceptance]``) and ``[export]``."""

    export: ExportSettings = ExportSettings()

    default_preset = "align"
    aligner_config_class = staticmethod(config_class)


def align_pair(
    query_path,
    reference_path,
    protocol: AlignProtocol,
    *,
    device: str = "auto",
    need_footprint: bool = False,
    plot: str | Path | None = None,
    footprint_px: float | None = None,
    out: str | Path = "out/align",
) -> dict:
    """Align ``query_path`` to ``reference_path`` with ``protocol`` (its aligner or cascade, ``[match]``,
    ``[acceptance]`` and ``[export]``); returns the result dict ``geoloc align`` prints (the hint of the
    rotation search is 0°). ``footprint_px``: the expected side of the query's footprint in reference pixels.

    Raises :class:`~geoloc.errors.GeoreferenceError` when ``need_footprint`` and the reference has no
    georeferencing (checked before any matching), and :class:`~geoloc.errors.DegenerateGeometryError` when no
    usable homography is found (after writing ``plot``, so failures can be inspected). The export's GIS files go
    to ``out``/exports when the reference is georeferenced.
    """
    t_start = time.perf_counter()
    query, reference = GeoRaster.open(query_path), GeoRaster.open(reference_path)
    if need_footprint:
        reference.require_georeference()
    t_setup = time.perf_counter()
    try:  # the device is resolved by aligners that use one: "auto" must not import torch for SIFT
        chain = AlignerChain.from_spec(protocol.aligner, protocol.aligners, device, protocol.cascade)
    except ImportError as exc:
        raise AlignerUnavailableError(
            f"aligner {protocol.aligner!r} cannot be imported: {exc}",
            hint="run `geoloc aligners` to see what is available",
        ) from exc
    except AlignerUnavailableError as exc:
        exc.hint = exc.hint or "run `geoloc aligners` to see what is available here and why"
        raise
    t_setup = time.perf_counter() - t_setup
    q, r = prepare_image(query), prepare_image(reference)
    t_read = time.perf_counter()
    match = protocol.match
    loc = localize(
        chain,
        q,
        r,
        settings=match,
        policy=AcceptancePolicy.from_settings(protocol.acceptance),
        expected=Expectation(side_px=footprint_px),
        georef=reference.georeference,
    )
    t_done = time.perf_counter()
    (wq, hq), (wr, hr) = q.size, r.size
    outline = project_points(loc.H, densify_ring(image_corners(wq, hq))) if loc.usable else None
    if plot is not None:
        kq = loc.inliers_query if loc.inliers_query is not None else np.zeros((0, 2))
        kr = loc.inliers_ref if loc.inliers_ref is not None else np.zeros((0, 2))
        write_png(plot, draw_matches(q.image, r.image, kq, kr, np.ones(len(kq), bool), outline))
    if not loc.usable:
        if loc.H is not None and loc.n_inliers >= match.min_inliers:
            raise DegenerateGeometryError(
                f"degenerate homography: {loc.reason} ({loc.n_inliers} inliers of {loc.n_matches})",
                path=query_path,
                hint="the match is probably wrong; try --rotation-search quarter, another --aligner or a cascade "
                "such as sift+xfeat",
            )
        raise DegenerateGeometryError(
            f"no homography: {loc.reason} from {loc.n_matches} correspondences",
            path=query_path,
            hint="the images may not overlap; try --rotation-search quarter, another --aligner or a larger --threshold",
        )

    decided = next(e.aligner for e in chain.entries if e.name == loc.aligner)
    cascade = len(chain.entries) > 1
    result = {
        "ok": True,
        "schema_version": SCHEMA_VERSION,
        **loc.to_record(),
        "query": str(query_path),
        "reference": str(reference_path),
        "cascade": chain.name if cascade else None,
        "attempts": [a.to_dict() for a in loc.attempts] if cascade else None,  # a cascade's, even of one
        "device": decided.device,
        "query_size": [wq, hq],
        "reference_size": [wr, hr],
        "rotation_deg": None if match.rotation_search == "hint" and loc.rotation_deg == 0.0 else loc.rotation_deg,
        "inliers_by_rotation": loc.inliers_by_rotation if len(loc.inliers_by_rotation) > 1 else None,
        "scale": loc.scale,
        "method": match.method,
        "threshold": match.threshold,
        "homography": loc.H.tolist(),
        "evidence": loc.evidence,
        "timing": {
            "setup": t_setup,
            "read": t_read - t_start - t_setup,
            "align": loc.timing.get("align", 0.0),
            "homography": max(0.0, t_done - t_read - loc.timing.get("align", 0.0)),
            "aligner": {a.aligner: a.seconds for a in loc.attempts},
            "total": time.perf_counter() - t_start,
        },
        "footprint": None,
    }
    if loc.footprint is not None:
        exporter = Exporter.for_run(out, protocol.export)
        if exporter is not None:
            exporter.prepare()
        result.update(
            placed_fields(
                PlacedFit(loc.H, loc.inliers_query, loc.inliers_ref, q.size, reference.georeference),
                centre=loc.footprint.center,
                exporter=exporter,
                key=Path(query_path).stem,
                photo=q,
                photo_path=query_path,
            )
        )
        props = {k: result[k] for k in FOOTPRINT_PROPERTIES if k in result}
        result["footprint"] = footprint_feature(loc.footprint, props)
    return result
