"""``geoloc align QUERY REFERENCE``: match two images, fit a homography, and project the query footprint
(:func:`geoloc.alignment.align_pair`, with the ``align`` preset and the options given)."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Optional

import typer

from geoloc.alignment import AlignProtocol, align_pair
from geoloc.cli.common import (
    AlignerOpt,
    CascadeOpt,
    DeviceOpt,
    ExportCrsOpt,
    ExportOpt,
    FormatOpt,
    MethodOpt,
    OutOpt,
    OutputFormat,
    PlotOpt,
    ProtocolOpt,
    RotationSearchOpt,
    ThresholdOpt,
    check_device,
    finite,
    handle_errors,
    plot_dir,
    print_json,
    shared_overrides,
)
from geoloc.config.protocol import resolve_protocol
from geoloc.georef.geojson import write_geojson
from geoloc.run.safepath import safe_stem


class Photometric(str, enum.Enum):
    none = "none"
    clahe = "clahe"
    standardize = "standardize"
    gradient = "gradient"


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
        ("matches", str(result["matches"])),
        ("inliers", f"{result['inliers']} ({result['method']}, {result['threshold']:g} px)"),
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
            ("footprint area", f"{p['area_m2'] / 1e6:.4g} km²"),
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
    protocol: ProtocolOpt = "align",
    output_format: FormatOpt = OutputFormat.table,
    plot: PlotOpt = False,
    geojson: Path | None = typer.Option(
        None, "--geojson", help="Write the query footprint as a GeoJSON FeatureCollection."
    ),
    rotation_search: RotationSearchOpt = None,
    cascade: CascadeOpt = None,
    footprint_px: float | None = typer.Option(
        None,
        "--footprint-px",
        min=1.0,
        callback=finite,
        help="Expected side of the query's footprint in reference pixels: resample the query to that scale.",
    ),
    photometric: Optional[Photometric] = typer.Option(
        None, "--photometric", help="Photometric normalization of both images. Default: the protocol's (none)."
    ),
    method: MethodOpt = None,
    threshold: ThresholdOpt = None,
    min_inliers: Optional[int] = typer.Option(
        None, "--min-inliers", min=4, help="Fewer inliers than this means no homography. Default: the protocol's."
    ),
    device: DeviceOpt = "auto",
    export: ExportOpt = None,
    export_crs: ExportCrsOpt = None,
    out: OutOpt = Path("out/align"),
):
    """Align QUERY to REFERENCE: correspondences, inliers, homography, timing, and the query footprint; with
    --plot, OUT/plots/<query>.png shows the matches and the projected outline. Settings: the `align` preset
    (pipelines/align.toml), the options given override it."""
    check_device(device)
    plots = plot_dir(out, plot)
    own = {
        "match.photometric": photometric.value if photometric else None,
        "match.method": method.value if method else None,
        "match.threshold": threshold,
        "match.min_inliers": min_inliers,
        "acceptance.min_inliers": None if min_inliers is None else float(min_inliers),
    }
    shared = shared_overrides(aligner, cascade, rotation_search, export, export_crs, **own)
    preset = resolve_protocol(AlignProtocol, protocol, shared)
    result = align_pair(
        query,
        reference,
        preset,
        device=device,
        need_footprint=geojson is not None or preset.export.enabled,
        plot=None if plots is None else plots / f"{safe_stem(query.stem, 'query')}.png",
        footprint_px=footprint_px,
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
