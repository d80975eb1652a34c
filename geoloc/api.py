"""The public Python API, re-exported at the package's top: ``geoloc.align``, ``geoloc.localize_photo`` (with
its ``geoloc.PhotoMetadata``) and ``geoloc.localize_frame``. Each runs what the matching command runs on one item,
with the same presets, and returns its result object; nothing is written to disk.

Images are paths (anything GDAL reads) or arrays ``(H, W)`` / ``(H, W, 3)``; references and candidates must be
georeferenced (a GeoTIFF, a JPEG/PNG with a world file, or an EarthMatch surround named by its tile id).
Coordinates are (lon, lat) in degrees (WGS84), distances in metres.
"""

from __future__ import annotations

from pathlib import Path

from geoloc.alignment import AlignProtocol
from geoloc.astronaut.dataset import read_query_folder
from geoloc.astronaut.layout import is_candidate_name
from geoloc.astronaut.protocol import Protocol
from geoloc.astronaut.specs import CandidateSpec, PhotoMetadata, QuerySpec
from geoloc.astronaut.verify import QueryOutcome, verify_query
from geoloc.config.protocol import resolve_protocol
from geoloc.errors import InputError
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image
from geoloc.localization.acceptance import AcceptancePolicy
from geoloc.localization.cascade import AlignerChain
from geoloc.localization.core import Localization, Placement, localize
from geoloc.uav.frames import Pose
from geoloc.uav.localize import localize_frame as _localize_frame
from geoloc.uav.localize import read_frame
from geoloc.uav.protocol import UavProtocol
from geoloc.uav.tiles import Tile


def align(
    query,
    reference,
    *,
    protocol: str | AlignProtocol = "align",
    aligner: str | None = None,
    device: str = "cpu",
) -> Localization:
    """Localize ``query`` in ``reference`` as ``geoloc align`` does, with ``protocol`` (the ``align`` preset by
    default: its aligner, ``[match]`` and ``[acceptance]``) or ``aligner`` (a name or a cascade such as
    ``"sift+loretta"``). With a georeferenced reference (a path GDAL reads with a transform, or a
    :class:`~geoloc.georef.raster.GeoRaster`) the result's ``footprint`` is the query's footprint on the map.

    Returns a :class:`~geoloc.localization.core.Localization`: ``status`` (a
    :class:`~geoloc.localization.record.Status`: ``localized`` / ``weak`` / ``not_localized``), ``H`` (3, 3): query
    pixels → reference pixels, inlier correspondences, evidence; ``to_record()`` gives its record fields.
    """
    proto = resolve_protocol(AlignProtocol, protocol, {"aligner": aligner} if aligner else None)
    ref = GeoRaster.open(reference) if isinstance(reference, (str, Path)) else reference
    qry = GeoRaster.open(query) if isinstance(query, (str, Path)) else query
    return localize(
        AlignerChain.from_spec(proto.aligner, proto.aligners, device, proto.cascade),
        qry,
        ref,
        settings=proto.match,
        policy=AcceptancePolicy.from_settings(proto.acceptance),
        georef=ref.georeference if isinstance(ref, GeoRaster) else None,
    )


def localize_photo(
    photo,
    candidates=None,
    *,
    metadata: PhotoMetadata = PhotoMetadata(),
    rotation_hints: list[int] | None = None,
    protocol: str | Protocol = "earthmatch-aims",
    aligner: str | None = None,
    device: str = "cpu",
) -> QueryOutcome:
    """Localize an astronaut photo among its retrieved ``candidates`` as ``geoloc astronaut`` does (iterative
    coregistration, physical priors, ``p_correct``), with ``protocol`` (a preset name, path or object) and its
    aligner, or ``aligner``.

    ``photo``: an EarthMatch query folder (the photo and its ``pred_*`` candidates, metadata from the names), or
    the photo's file with ``candidates`` (georeferenced rasters, best first), its ``metadata``
    (:class:`~geoloc.astronaut.specs.PhotoMetadata`: ``focal_mm``, ``tilt_deg``, ``cloud_pct``, ``nadir``) and per
    candidate its 90°-step ``rotation_hints``.

    Returns a :class:`~geoloc.astronaut.verify.QueryOutcome`: ``record`` is the query record
    (data_specs/astronaut-query-record.schema.json: ``status``, ``footprint`` GeoJSON, ``centre``,
    ``p_correct``…), ``candidates`` one record per candidate and aligner.
    """
    proto = resolve_protocol(Protocol, protocol, {"aligner": aligner} if aligner else None)
    photo = Path(photo)
    if photo.is_dir():
        if candidates is not None:
            raise InputError("give a query folder, or a photo with its candidates, not both", path=photo)
        spec = read_query_folder(photo)
    else:
        if not candidates:
            raise InputError("a photo needs its candidates", path=photo, hint="give candidates=[raster, …]")
        paths = [Path(c) for c in candidates]
        hints = list(rotation_hints or [0] * len(paths))
        if len(hints) != len(paths):
            raise InputError(f"{len(hints)} rotation hints for {len(paths)} candidates")
        if any(is_candidate_name(p.name) for p in paths):
            raise InputError("EarthMatch candidates go in their query folder", hint="give the folder as photo")
        spec = QuerySpec(
            photo.stem,
            photo,
            tuple(CandidateSpec(i, p, int(h)) for i, (p, h) in enumerate(zip(paths, hints))),
            metadata=metadata,
        )
    al = AlignerChain.from_spec(proto.aligner, proto.aligners, device, proto.cascade)
    return verify_query(spec, al, proto, AcceptancePolicy.from_settings(proto.acceptance))


def localize_frame(
    frame,
    tile,
    lon: float,
    lat: float,
    *,
    yaw_deg: float | None = None,
    altitude_m: float | None = None,
    protocol: str | UavProtocol = "uavloc-m3",
    aligner: str | None = None,
    device: str = "cpu",
) -> Localization:
    """Localize one UAV frame on a georeferenced ``tile`` (a path or a GeoRaster) around its GPS ``lon``, ``lat``,
    as ``geoloc uav`` does: crop around the GPS pixel, align, homography footprint and view centre, with
    ``protocol``'s settings and acceptance (``yaw_deg``: heading of the image top, clockwise from north;
    ``altitude_m`` above ground, for the preset's scale normalization).

    Returns a :class:`~geoloc.localization.core.Localization` of the frame in its crop (``H`` (3, 3): frame pixels
    → crop pixels), ``status`` ``localized`` / ``weak`` / ``not_localized``, the match's numbers, and its
    ``placement`` on the tile (:class:`~geoloc.localization.core.Placement`: the crop window, ``centre_lonlat``,
    the centre and corners in tile pixels); its ``footprint`` in WGS84.
    """
    proto = resolve_protocol(UavProtocol, protocol, {"aligner": aligner} if aligner else None)
    # (H, W) or (H, W, 3) uint8, whatever the input's layout (band-first arrays included).
    pixels = read_frame(frame) if isinstance(frame, (str, Path)) else prepare_image(frame).image
    raster = GeoRaster.open(tile).require_georeference() if isinstance(tile, (str, Path)) else tile
    name = Path(raster.path).stem if getattr(raster, "path", None) else "tile"
    al = AlignerChain.from_spec(proto.aligner, proto.aligners, device, proto.cascade)
    return _localize_frame(
        pixels,
        Tile(name, raster),
        Pose(float(lon), float(lat), yaw_deg, altitude_m),
        al,
        proto.localize,
        proto.match,
        AcceptancePolicy.from_settings(proto.acceptance),
    )


__all__ = ["align", "localize_photo", "localize_frame", "Localization", "PhotoMetadata", "Placement", "QueryOutcome"]
