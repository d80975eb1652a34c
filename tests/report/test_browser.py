"""Reports opened in a real headless Chromium: no console error, no request leaves the file, as many features
drawn as the GeoJSON holds, filters, and, by pixel, a footprint and a photo quicklook drawn where they lie."""

from __future__ import annotations

import io
import json
import math
import os
import re
from collections import Counter

import numpy as np
import pytest
import rasterio
from PIL import Image
from pyproj import Transformer

from geoloc.report.browser import Browser, find_chromium
from geoloc.report.page import write_report

if find_chromium() is None:
    if os.environ.get("CI"):
        raise RuntimeError("CI needs Chromium for the report's browser tests (.ci/run installs it)")
    pytest.skip(
        "no Chromium found (apt-get install chromium): the report's browser tests need it", allow_module_level=True
    )

GEOJSON = {"astronaut": "footprints.geojson", "uav": "uav.geojson"}
GEOJSON_KEY = {"astronaut": "query_id", "uav": "key"}
READY = "window.geolocReport && geolocReport.ready"
FRAME = "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))"


@pytest.fixture(scope="module", params=["astronaut", "uav"])
def opened(request, astronaut_export_run, uav_export_run):
    if request.param == "astronaut":
        out, references = astronaut_export_run, None
    else:
        out, regions = uav_export_run
        references = [t.raster for r in regions.regions for t in r.tiles.tiles]
    path = write_report(out, references)
    with Browser(1200, 900) as browser:
        browser.open(path)
        browser.wait_for(READY)
        yield request.param, out, browser


def _page_pixel(view: dict, lon: float, lat: float) -> tuple[float, float]:
    """Where Leaflet draws (lon, lat) on the page: spherical Mercator at the map's zoom, about its centre."""
    world = 256 * 2 ** view["zoom"]

    def project(lo, la):
        s = math.sin(math.radians(la))
        return (lo + 180) / 360 * world, (0.5 - math.log((1 + s) / (1 - s)) / (4 * math.pi)) * world

    x, y = project(lon, lat)
    cx, cy = project(view["lon"], view["lat"])
    return view["left"] + view["width"] / 2 + x - cx, view["top"] + view["height"] / 2 + y - cy


def _screenshot(browser) -> np.ndarray:
    browser.evaluate(FRAME)
    return np.asarray(Image.open(io.BytesIO(browser.screenshot())).convert("RGB")).astype(int)


def test_no_console_error_and_no_request_leaves_the_file(opened):
    _, _, browser = opened
    assert browser.console_errors == []
    assert browser.requests and all(u.startswith(("file:", "data:")) for u in browser.requests), browser.requests


def test_drawn_features_equal_the_geojson(opened):
    pipeline, out, browser = opened
    features = json.loads((out / GEOJSON[pipeline]).read_text())["features"]
    assert browser.evaluate("geolocReport.geojsonDrawn") == len(features)
    drawn = browser.evaluate("geolocReport.drawn")
    for kind, n in Counter(f["properties"]["kind"] for f in features).items():
        expected = n + (drawn.get("centre", 0) - n if pipeline == "astronaut" and kind == "centre" else 0)
        assert drawn[kind] == expected, kind
    exported = sum(
        1
        for line in (out / ("queries.jsonl" if pipeline == "astronaut" else "frames.jsonl")).open()
        if json.loads(line).get("export", {}).get("geotiff")
    )
    assert drawn["photo"] == exported


def test_status_filter_hides_that_status(opened):
    pipeline, out, browser = opened
    features = json.loads((out / GEOJSON[pipeline]).read_text())["features"]
    items = browser.evaluate("JSON.parse(document.getElementById('geoloc-data').textContent).items")
    status = items["status"][0]
    hidden = {key for key, s in zip(items["id"], items["status"]) if s == status}
    key = GEOJSON_KEY[pipeline]
    footprints = [f for f in features if f["properties"]["kind"] == "footprint"]
    toggle = f"document.querySelector('input[data-field=status][data-value=\"{status}\"]').click()"
    browser.evaluate(toggle)
    try:
        left = browser.evaluate("geolocReport.drawn.footprint || 0")
        assert left == sum(f["properties"][key] not in hidden for f in footprints)
        assert left < len(footprints)
    finally:
        browser.evaluate(toggle)
    assert browser.evaluate("geolocReport.geojsonDrawn") == len(features)


def _first_exported(out, pipeline):
    log = out / ("queries.jsonl" if pipeline == "astronaut" else "frames.jsonl")
    for i, line in enumerate(log.open()):
        r = json.loads(line)
        if r.get("export", {}).get("geotiff"):
            return i, r
    raise AssertionError("no exported item")


def test_a_footprint_is_drawn_on_its_outline(opened):
    pipeline, out, browser = opened
    index, record = _first_exported(out, pipeline)
    browser.evaluate(f"geolocReport.isolate('footprint', {index})")
    shot = _screenshot(browser)
    view = browser.evaluate("geolocReport.view()")
    green = (0x1A, 0x98, 0x50)  # the page's STATUS_COLOURS
    colour = np.array({"localized": green, "weak": (0xF9, 0x8E, 0x09)}.get(record["status"], (0xD7, 0x30, 0x27)))
    ring = np.array(record["footprint"]["coordinates"][0])
    hits = 0
    for a, b in zip(ring[:-1], ring[1:]):  # each edge's midpoint: within 2 px, a pixel of the outline's colour
        x, y = _page_pixel(view, *((a + b) / 2))  # (antialiased: nearer to it than to the white map)
        patch = shot[round(y) - 2 : round(y) + 3, round(x) - 2 : round(x) + 3].reshape(-1, 3)
        hits += bool((np.abs(patch - colour).sum(axis=1) < np.abs(patch - 255).sum(axis=1) / 2).any())
    assert hits == len(ring) - 1
    cx, cy = _page_pixel(view, *ring[:-1].mean(axis=0))  # inside: the faint fill over the white map
    assert shot[round(cy), round(cx)].min() > 200
    browser.evaluate("geolocReport.show(Object.keys(geolocReport.groups))")


def test_a_photo_quicklook_is_drawn_where_the_cog_lies(opened):
    pipeline, out, browser = opened
    index, record = _first_exported(out, pipeline)
    browser.evaluate(f"geolocReport.isolate('photo', {index})")
    shot = _screenshot(browser)
    view = browser.evaluate("geolocReport.view()")
    with rasterio.open(out / record["export"]["geotiff"]) as cog:
        pixels = cog.read()
        to_lonlat = Transformer.from_crs(cog.crs, "EPSG:4326", always_xy=True)
        checked = 0
        for fr, fc in [(0.5, 0.5), (0.35, 0.4), (0.6, 0.65)]:
            row, col = int(cog.height * fr), int(cog.width * fc)
            if pixels[-1, row - 3 : row + 4, col - 3 : col + 4].min() < 255:
                continue  # outside the photo
            expected = pixels[:-1, row - 3 : row + 4, col - 3 : col + 4].reshape(pixels.shape[0] - 1, -1).mean(axis=1)
            x, y = _page_pixel(view, *to_lonlat.transform(*cog.xy(row, col)))
            seen = shot[round(y) - 1 : round(y) + 2, round(x) - 1 : round(x) + 2].reshape(-1, 3).mean(axis=0)
            assert np.abs(seen - np.broadcast_to(expected, 3)).max() < 40, (seen, expected)
            checked += 1
    assert checked >= 2
    x0, y0 = _page_pixel(view, *to_lonlat.transform(*cog.xy(-cog.height, -cog.width)))  # far off the photo
    assert (shot[round(y0), round(x0)] > 240).all()
    browser.evaluate("geolocReport.show(Object.keys(geolocReport.groups))")


@pytest.mark.parametrize("kind", ["footprint", "photo"])
def test_a_click_on_an_item_zooms_to_it_and_opens_its_popup(opened, kind):
    pipeline, out, browser = opened
    index, record = _first_exported(out, pipeline)
    browser.evaluate(f"geolocReport.isolate('{kind}', {index})")
    fitted = browser.evaluate("geolocReport.view()")
    browser.evaluate(f"void geolocReport.map.setZoom({fitted['zoom'] - 2}, {{animate: false}})")
    browser.evaluate(FRAME)
    view = browser.evaluate("geolocReport.view()")
    ring = np.array(record["footprint"]["coordinates"][0])
    x, y = _page_pixel(view, *ring[:-1].mean(axis=0))
    try:
        for event in ("mousePressed", "mouseReleased"):
            browser.call("Input.dispatchMouseEvent", type=event, x=x, y=y, button="left", clickCount=1)
        text = browser.wait_for("(document.querySelector('.leaflet-popup-content') || {}).textContent")
        assert f"id{record[GEOJSON_KEY[pipeline]]}" in text and f"status{record['status']}" in text
        zoomed = browser.wait_for(
            f"geolocReport.map.getZoom() > {view['zoom']} && !geolocReport.map._animatingZoom && geolocReport.view()"
        )
        assert zoomed["zoom"] >= fitted["zoom"] - 0.5  # fitted to the item again (tighter padding than isolate's)
        cx, cy = _page_pixel(zoomed, *ring[:-1].mean(axis=0))
        assert abs(cx - (zoomed["left"] + zoomed["width"] / 2)) < 0.2 * zoomed["width"]
        assert abs(cy - (zoomed["top"] + zoomed["height"] / 2)) < 0.2 * zoomed["height"]
    finally:
        browser.evaluate("void geolocReport.map.closePopup(); geolocReport.show(Object.keys(geolocReport.groups))")


@pytest.fixture(scope="module")
def bench_report(tmp_path_factory):
    from typer.testing import CliRunner

    from geoloc.cli.main import app
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image
    from geoloc.levirgm.make import SplitPlan, make_dataset
    from geoloc.levirgm.sources import AlignedSource
    from geoloc.sampledata import sentinel2_band

    img = prepare_image(GeoRaster.open(sentinel2_band("B04"))).image[:1000, :1000]
    src = AlignedSource("s2_red_self", "s2", img, img, np.ones(img.shape, bool), 10.0, (2, 2))
    root = tmp_path_factory.mktemp("bench-data")
    make_dataset(root, SplitPlan(0, 0, 2, seed=1), sources=[src], cache_dir=root / "cache")
    out = tmp_path_factory.mktemp("bench-run")
    res = CliRunner().invoke(
        app,
        ["bench", "--data", str(root), "--aligners", "orb,sift", "--out", str(out), "-q"],
        env={"GEOLOC_DEBUG": None},
    )
    assert res.exit_code == 0, res.stderr
    return out


def test_bench_report_draws_the_pck_curves(bench_report):
    summary = json.loads((bench_report / "results.json").read_text())
    with Browser(1000, 800) as browser:
        browser.open(bench_report / "report.html")
        browser.wait_for(READY)
        assert browser.console_errors == []
        curves = browser.evaluate("Array.from(document.querySelectorAll('.pck-curve'), e => e.dataset.method)")
        assert curves == [m for m, v in summary["methods"].items() if v["curve"]]
        assert browser.evaluate("getComputedStyle(document.getElementById('map-area')).display") == "none"
        rows = browser.evaluate("Array.from(document.querySelectorAll('#tables tr'), r => r.cells[0].textContent)")
        assert rows[1:] == list(summary["methods"])


def test_draped_photos_load_one_per_localized_item_and_follow_the_slider_and_toggle(opened):
    pipeline, out, browser = opened
    browser.evaluate("geolocReport.show(Object.keys(geolocReport.groups))")
    log = out / ("queries.jsonl" if pipeline == "astronaut" else "frames.jsonl")
    placed = sum(1 for r in map(json.loads, log.open()) if r.get("footprint") and r["status"] == "localized")
    images = "Array.from(document.querySelectorAll('.leaflet-pane img.photo-overlay'))"
    assert placed and browser.evaluate(f"{images}.length") == placed
    assert browser.evaluate(f"{images}.every(i => i.complete && i.naturalWidth > 0)")
    slide = "(s => {{ s.value = {}; s.dispatchEvent(new Event('input')); }})(document.getElementById('drape-opacity'))"
    browser.evaluate(slide.format(30))
    assert set(browser.evaluate(f"{images}.map(i => getComputedStyle(i).opacity)")) == {"0.3"}
    browser.evaluate(slide.format(85))
    toggle = "document.getElementById('drape-toggle').click()"
    browser.evaluate(toggle)
    assert browser.evaluate(f"{images}.length") == 0
    browser.evaluate(toggle)
    assert browser.evaluate(f"{images}.length") == placed


def test_the_item_popup_links_its_match_view_and_it_opens(opened):
    pipeline, out, browser = opened
    matches = browser.evaluate("JSON.parse(document.getElementById('geoloc-data').textContent).matches")
    assert matches
    for m in matches:
        html = browser.evaluate(f"geolocReport.itemPopup({m['i']})")
        href = re.search(r"class='match-link' href='([^']+)'", html).group(1)
        assert "match" in href and (out / href).is_file()
        width = browser.evaluate(
            f"new Promise(r => {{ const im = new Image(); im.onload = () => r(im.naturalWidth); "
            f"im.onerror = () => r(0); im.src = {json.dumps(href)}; }})"
        )
        assert 0 < width <= 1024
