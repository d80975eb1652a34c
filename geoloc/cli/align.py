"""``geoloc align QUERY REFERENCE``: match two images, fit a homography, and project the query footprint.

Both inputs are read with :meth:`GeoRaster.open` (any GDAL raster: GeoTIFF, JP2, PNG/JPG with a world
file) and made 8-bit by :func:`prepare_image`. When the reference is georeferenced the result includes
the query footprint as a GeoJSON Feature (properties: data_specs/footprints.md).
"""

from __future__ import annotations

import enum
import time
from pathlib import Path

import numpy as np
import typer

from geoloc.cli.common import (
    AlignerOpt,
    CascadeOpt,
    DeviceOpt,
    ExportCrsOpt,
    ExportOpt,
    FormatOpt,
    Method,
    MethodOpt,
    OutOpt,
    OutputFormat,
    PlotOpt,
    RotationSearchOpt,
    ThresholdOpt,
    check_device,
    finite,
    handle_errors,
    plot_dir,
    print_json,
)
from geoloc.errors import AlignerUnavailableError, DegenerateGeometryError
from geoloc.export.item import Exporter, ExportSettings
from geoloc.geometry.verify import image_corners, project_points
from geoloc.georef.footprint import densify_ring
from geoloc.georef.geojson import footprint_feature, write_geojson
from geoloc.georef.raster import GeoRaster
from geoloc.imaging import prepare_image
from geoloc.localization import AcceptancePolicy, FixedRule, MatchSettings, build_chain, localize
from geoloc.localization.record import SCHEMA_VERSION, placed_fields, status_fields
from geoloc.plotting import draw_matches, write_png
from geoloc.safepath import safe_stem

#: Fewer RANSAC/MAGSAC inliers than this is reported as "no homography": a handful of inliers is what a
#: robust fit finds among random matches of unrelated images.
DEFAULT_MIN_INLIERS = 10
DEFAULT_ALIGNER = "sift"


class Photometric(str, enum.Enum):
    none = "none"
    clahe = "clahe"
    standardize = "standardize"
    gradient = "gradient"


def align_files(
    query_path,
    reference_path,
    *,
    aligner: str = "sift",
    method: str = "magsac",
    threshold: float = 3.0,
    rotation_search: str = "hint",
    device: str = "auto",
    min_inliers: int = DEFAULT_MIN_INLIERS,
    need_footprint: bool = False,
    plot: str | Path | None = None,
    cascade: str = "first",
    footprint_px: float | None = None,
    photometric: str = "none",
    export=None,
    out: str | Path = "out/align",
) -> dict:
    """Align ``query_path`` to ``reference_path`` through the localization core; returns the result dict the
    command prints. ``aligner`` may be a cascade (``sift+loretta``, tried in order; ``cascade`` = first | best);
    ``rotation_search``: a mode of :mod:`geoloc.localization.rotation` (the hint is 0°).

    Raises :class:`~geoloc.errors.GeoreferenceError` when ``need_footprint`` and the reference has no
    georeferencing (checked before any matching), and :class:`~geoloc.errors.DegenerateGeometryError`
    when no usable homography is found (after writing ``plot``, so failures can be inspected). ``export``
    (:class:`~geoloc.export.item.ExportSettings`): the query's GIS files in ``out``/exports when the reference is
    georeferenced.
    """
    t_start = time.perf_counter()
    query, reference = GeoRaster.open(query_path), GeoRaster.open(reference_path)
    if need_footprint:
        reference.require_georeference()
    t_setup = time.perf_counter()
    try:  # the device is resolved by aligners that use one: "auto" must not import torch for SIFT
        chain = build_chain(aligner, lambda name: None, device, cascade)
    except ImportError as exc:
        raise AlignerUnavailableError(
            f"aligner {aligner!r} cannot be imported: {exc}", hint="run `geoloc aligners` to see what is available"
        ) from exc
    except AlignerUnavailableError as exc:
        exc.hint = exc.hint or "run `geoloc aligners` to see what is available here and why"
        raise
    t_setup = time.perf_counter() - t_setup
    q, r = prepare_image(query), prepare_image(reference)
    t_read = time.perf_counter()

    settings = MatchSettings(
        method=method,
        threshold=threshold,
        min_inliers=min_inliers,
        rotation_search=rotation_search,
        photometric=photometric,
    )
    loc = localize(
        chain,
        q,
        r,
        settings=settings,
        policy=AcceptancePolicy(FixedRule(min_inliers=min_inliers)),
        footprint_side_px=footprint_px,
        reference_transform=reference.transform if reference.georeferenced else None,
        reference_crs=reference.crs if reference.georeferenced else None,
    )
    t_done = time.perf_counter()
    (wq, hq), (wr, hr) = q.size, r.size
    outline = project_points(loc.H, densify_ring(image_corners(wq, hq))) if loc.usable else None
    if plot is not None:
        kq = loc.inliers_query if loc.inliers_query is not None else np.zeros((0, 2))
        kr = loc.inliers_ref if loc.inliers_ref is not None else np.zeros((0, 2))
        write_png(plot, draw_matches(q.image, r.image, kq, kr, np.ones(len(kq), bool), outline))
    if not loc.usable:
        degenerate = loc.H is not None and loc.n_inliers >= min_inliers
        if degenerate:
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
    result = {
        "ok": True,
        "schema_version": SCHEMA_VERSION,
        **status_fields("localized"),
        "query": str(query_path),
        "reference": str(reference_path),
        "aligner": loc.aligner,
        "cascade": chain.name if len(chain.entries) > 1 else None,
        "attempts": [a.to_dict() for a in loc.attempts] if len(chain.entries) > 1 else None,
        "device": decided.device,
        "query_size": [wq, hq],
        "reference_size": [wr, hr],
        "rotation_deg": None if rotation_search == "hint" and loc.rotation_deg == 0.0 else loc.rotation_deg,
        "inliers_by_rotation": loc.inliers_by_rotation if len(loc.inliers_by_rotation) > 1 else None,
        "scale": loc.scale,
        "method": method,
        "threshold": threshold,
        "n_correspondences": loc.n_matches,
        "n_inliers": loc.n_inliers,
        "inlier_ratio": loc.inlier_ratio,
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
        exporter = Exporter.for_run(out, export)
        if exporter is not None:
            exporter.prepare()
        result.update(
            placed_fields(
                loc.H,
                loc.inliers_query,
                loc.inliers_ref,
                q.size,
                reference.transform,
                reference.crs,
                centre=loc.footprint.center,
                exporter=exporter,
                key=Path(query_path).stem,
                photo=q,
                photo_path=query_path,
            )
        )
        props = {
            k: result[k]
            for k in (
                "query",
                "reference",
                "aligner",
                "cascade",
                "rotation_deg",
                "scale",
                "method",
                "threshold",
                "n_correspondences",
                "n_inliers",
                "inlier_ratio",
                "homography",
                "uncertainty_m",
                "uncertainty_corners_m",
            )
            if k in result
        }
        result["footprint"] = footprint_feature(loc.footprint, props)
    return result


def _print_table(result: dict) -> None:
    import json

    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"align {result['query']} → {result['reference']}", show_header=False)
    table.add_column("field", style="bold")
    table.add_column("value")
    t = result["timing"]
    rows = [
        ("aligner", f"{result['aligner']} ({result['device']})"),
        ("rotation", "-" if result["rotation_deg"] is None else f"{result['rotation_deg']:g}°"),
        ("correspondences", str(result["n_correspondences"])),
        ("inliers", f"{result['n_inliers']} ({result['method']}, {result['threshold']:g} px)"),
        ("inlier ratio", f"{result['inlier_ratio']:.3f}"),
        ("homography", "\n".join("  ".join(f"{v: .6g}" for v in row) for row in result["homography"])),
        (
            "time",
            f"read {t['read']:.2f} s, align {t['align']:.2f} s, homography {t['homography']:.3f} s, "
            f"total {t['total']:.2f} s",
        ),
    ]
    feat = result["footprint"]
    if feat is not None:
        p = feat["properties"]
        rows += [
            ("footprint centre", f"lon {p['centre_lon']:.6f}, lat {p['centre_lat']:.6f}"),
            ("footprint area", f"{p['area_km2']:.4g} km²"),
        ]
        if result.get("uncertainty_m") is not None:
            rows.append(("centre uncertainty", f"{result['uncertainty_m']:.3g} m (95 %)"))
    if result.get("export"):
        rows.append(
            (
                "export",
                result["export"].get("error") or ", ".join(v for k, v in result["export"].items() if k != "skipped"),
            )
        )
    for k, v in rows:
        table.add_row(k, v)
    console = Console(soft_wrap=True)
    console.print(table)
    if feat is not None:
        console.print(json.dumps(feat, ensure_ascii=False), markup=False, highlight=False, soft_wrap=True)


@handle_errors
def align_command(
    query: Path = typer.Argument(..., help="Query image (any GDAL raster: PNG, JPG, GeoTIFF, JP2...)."),
    reference: Path = typer.Argument(..., help="Reference image; georeferenced → the query footprint is computed."),
    aligner: AlignerOpt = None,
    output_format: FormatOpt = OutputFormat.table,
    plot: PlotOpt = False,
    geojson: Path | None = typer.Option(
        None, "--geojson", help="Write the query footprint as a GeoJSON FeatureCollection."
    ),
    rotation_search: RotationSearchOpt = "hint",
    cascade: CascadeOpt = None,
    footprint_px: float | None = typer.Option(
        None,
        "--footprint-px",
        min=1.0,
        callback=finite,
        help="Expected side of the query's footprint in reference pixels: resample the query to that scale.",
    ),
    photometric: Photometric = typer.Option(
        Photometric.none, "--photometric", help="Photometric normalization of both images."
    ),
    method: MethodOpt = Method.magsac,
    threshold: ThresholdOpt = 3.0,
    min_inliers: int = typer.Option(
        DEFAULT_MIN_INLIERS, "--min-inliers", min=4, help="Fewer inliers than this means no homography."
    ),
    device: DeviceOpt = "auto",
    export: ExportOpt = None,
    export_crs: ExportCrsOpt = None,
    out: OutOpt = Path("out/align"),
):
    """Align QUERY to REFERENCE: correspondences, inliers, homography, timing, and the query footprint; with
    --plot, OUT/plots/<query>.png shows the matches and the projected outline."""
    check_device(device)
    plots = plot_dir(out, plot)

    exports = ExportSettings(formats=export or (), crs=export_crs)
    result = align_files(
        query,
        reference,
        aligner=aligner or DEFAULT_ALIGNER,
        method=method.value,
        threshold=threshold,
        rotation_search=rotation_search,
        device=device,
        min_inliers=min_inliers,
        need_footprint=geojson is not None or exports.enabled,
        plot=None if plots is None else plots / f"{safe_stem(query.stem, 'query')}.png",
        cascade=cascade.value if cascade else "first",
        footprint_px=footprint_px,
        photometric=photometric.value,
        export=exports,
        out=out,
    )
    if geojson is not None:
        write_geojson(geojson, [result["footprint"]])
    if output_format is OutputFormat.json:
        print_json(result)
    else:
        _print_table(result)


def register(app: typer.Typer) -> None:
    app.command("align")(align_command)
