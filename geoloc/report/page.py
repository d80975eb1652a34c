"""``OUT/report.html``: one self-contained page — Leaflet's JS and CSS (its images as data URIs), the report's
own script and style, and the run's content as embedded JSON. It opens offline from ``file://`` and fetches
nothing unless a tile URL template is given."""

from __future__ import annotations

import base64
import json
import re
from html import escape
from importlib import resources
from pathlib import Path
from typing import Iterable

from geoloc.georef.raster import GeoRaster
from geoloc.report.chart import pck_svg, risk_coverage_svg
from geoloc.report.collect import Limits, collect
from geoloc.run.atomicio import atomic_write_text

REPORT_FILE = "report.html"
_HERE = resources.files("geoloc.report")
_LEAFLET = _HERE / "vendor" / "leaflet"


def leaflet_version() -> str:
    return json.loads((_LEAFLET / "leaflet.json").read_text())["version"]


def _leaflet_css() -> str:
    def inline(m: re.Match) -> str:
        data = (_LEAFLET / "images" / m.group(1)).read_bytes()
        return f"url(data:image/png;base64,{base64.b64encode(data).decode('ascii')})"

    return re.sub(r"url\(images/([\w.-]+\.png)\)", inline, (_LEAFLET / "leaflet.css").read_text())


_SCRIPT_ESCAPES = {ord(c): f"\\u{ord(c):04x}" for c in "<>&\u2028\u2029"}


def _script_json(data: dict) -> str:
    """JSON safe inside a ``<script>`` element: ``<``, ``>``, ``&`` and U+2028/2029 as ``\\uXXXX`` escapes, so no
    ``</script>`` or ``<!--`` ends or comments it out early; the parsed content is unchanged."""
    text = json.dumps(data, ensure_ascii=False, separators=(",", ":"))
    return text.translate(_SCRIPT_ESCAPES)


def render(content: dict, tiles: str | None = None) -> str:
    """The page's HTML for :func:`geoloc.report.collect.collect`'s ``content``; ``tiles``: a tile URL template
    (``{z}/{x}/{y}``) drawn under the map (None: the page fetches nothing)."""
    chart = pck_svg(content["pck"]) if content.get("pck") else ""
    if content.get("risk_coverage"):
        chart += risk_coverage_svg(content["risk_coverage"])
    licence = (_LEAFLET / "LICENSE").read_text().replace("--", "- -")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<meta name="generator" content="geoloc report, Leaflet {leaflet_version()}">
<title>{escape(content["title"])}</title>
<!-- Leaflet {leaflet_version()}, inlined:
{licence}-->
<style>{_leaflet_css()}</style>
<style>{(_HERE / "app.css").read_text()}</style>
</head><body>
<header><h1 id="title"></h1></header>
<div id="map-area"><div id="panel"><div id="filter-status"></div><div id="filter-aligner"></div>
<h3>Simplified</h3><ul id="notes"></ul></div><div id="map"></div></div>
<main><div id="tables"></div><div id="chart">{chart}</div>
<details id="settings"><summary>Settings</summary></details></main>
<script type="application/json" id="geoloc-data">{_script_json({**content, "tiles": tiles})}</script>
<script>{(_LEAFLET / "leaflet.js").read_text()}</script>
<script>{(_HERE / "app.js").read_text()}</script>
</body></html>
"""


def write_report(
    out_dir: str | Path,
    references: Iterable[GeoRaster] | None = None,
    tiles: str | None = None,
    limits: Limits = Limits(),
) -> Path:
    """Write ``out_dir/report.html`` for the run there (atomically); its path."""
    out_dir = Path(out_dir)
    path = out_dir / REPORT_FILE
    atomic_write_text(path, render(collect(out_dir, references, limits), tiles))
    return path
