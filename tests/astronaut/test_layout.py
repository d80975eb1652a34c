import json
import math

import numpy as np
import pytest
from pyproj import Transformer

from geoloc.astronaut import layout
from geoloc.astronaut.dataset import open_candidate, read_earthmatch
from geoloc.errors import GeoreferenceError, InputError
from geoloc.sampledata import shared_data_dir


def _aims_real():
    root = shared_data_dir()
    if root is None or not (root / "aims-real").is_dir():
        pytest.skip("shared data (../shared/data/aims-real) not available")
    return root / "aims-real"


def test_reader_on_real_shared_examples():
    root = _aims_real()
    ds = read_earthmatch(root)
    index = {e["mrf"]: e for e in json.loads((root / "index.json").read_text())}
    assert len(ds.queries) == len(index) == 5
    for q in ds.queries:
        e = index[q.mrf]
        assert q.error is None
        assert q.center == (e["center_lon"], e["center_lat"])
        assert (q.metadata.focal_mm, q.metadata.tilt_deg, q.metadata.cloud_pct) == (
            e["focal_mm"],
            e["tilt_deg"],
            e["cloud_pct"],
        )
        (c,) = q.candidates
        assert c.error is None and c.rank == 0
        assert c.rotation_deg == e["retrieval_rotation_hint_deg"]
        assert (c.name.z, c.name.row, c.name.col) == tuple(e["candidate_tile"])
        # The exact EPSG:3857 bounds of the surround, as meta.json gives them.
        opened = open_candidate(c)
        np.testing.assert_allclose(opened.raster.bounds, e["surround_bounds_epsg3857"], rtol=0, atol=1e-6)


def test_names_round_trip_on_generated_candidates():
    for z, row, col, rot in [(8, 90, 70, 0), (12, 2068, 3462, 180), (14, 6534, 3398, 270)]:
        name = layout.CandidateName.from_tile(3, rot, z, row, col)
        parsed = layout.parse_candidate_name(name.filename())
        assert (parsed.rank, parsed.rotation_deg, parsed.z, parsed.row, parsed.col) == (3, rot, z, row, col)
        parsed.check_corners()  # the corner fields written agree with the tile id
    q = layout.QueryName(45.12345, -93.5, 44.4, -93.1, 28.0, 1150.0, 75.0, "ISS051-E-43872")
    back = layout.parse_query_name(q.filename(decimals=5))
    assert back.mrf == q.mrf and back.lat == pytest.approx(45.12345) and back.focal_mm == 1150


@pytest.mark.parametrize(
    "name",
    [
        "@45.0@-93.3@44.4@0@1150@10@ISS051@.jpg",  # a field missing
        "@45.0@-93.3@44.4@-93.1@0@abc@10@ISS051@.jpg",  # not a number
        "@95.0@-93.3@44.4@-93.1@0@1150@10@ISS051@.jpg",  # latitude out of range
    ],
)
def test_malformed_query_names_are_refused(name):
    with pytest.raises(InputError):
        layout.parse_query_name(name)


def test_malformed_and_inconsistent_candidate_names_are_refused():
    good = layout.CandidateName.from_tile(0, 90, 13, 2946, 1972).filename()
    with pytest.raises(InputError):
        layout.parse_candidate_name(good.replace("rot90", "rot45"))
    with pytest.raises(InputError):
        layout.parse_candidate_name(good.replace("13_2946_1972", "13_2946"))
    edited = layout.parse_candidate_name(good.replace("13_2946_1972", "13_2950_1972"))
    with pytest.raises(GeoreferenceError):
        edited.check_corners()


def _independent_lonlat(z, row0, col0, tiles, size, u, v):
    """Pixel centre (u, v) of a tiles×tiles surround image of ``size`` px → lon/lat, by tile math + pyproj."""
    n = 2**z
    lon_w, lon_e = col0 / n * 360 - 180, (col0 + tiles) / n * 360 - 180
    lat_n = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * row0 / n))))
    lat_s = math.degrees(math.atan(math.sinh(math.pi * (1 - 2 * (row0 + tiles) / n))))
    fwd = Transformer.from_crs("EPSG:4326", "EPSG:3857", always_xy=True)
    inv = Transformer.from_crs("EPSG:3857", "EPSG:4326", always_xy=True)
    (x0, x1), (y0, y1) = fwd.transform([lon_w, lon_e], [lat_n, lat_s])
    x = x0 + (np.asarray(u) + 0.5) / size * (x1 - x0)
    y = y0 + (np.asarray(v) + 0.5) / size * (y1 - y0)
    return inv.transform(x, y), (lon_w, lon_e, lat_n, lat_s)


@pytest.mark.parametrize("z,row,col,size", [(8, 96, 70, 300), (10, 402, 286, 1024), (14, 5852, 2608, 768)])
def test_web_mercator_georeferencing_matches_independent_pyproj(tmp_path, z, row, col, size):
    import cv2

    name = layout.CandidateName.from_tile(0, 0, z, row, col)
    path = tmp_path / name.filename()
    cv2.imwrite(str(path), np.full((size, size, 3), 128, np.uint8))
    cand = read_earthmatch_single(tmp_path, path)
    raster = open_candidate(cand).raster
    rng = np.random.default_rng(0)
    u, v = rng.uniform(-0.5, size - 0.5, 50), rng.uniform(-0.5, size - 0.5, 50)
    lon, lat = raster.pixel_to_lonlat(u, v)
    (elon, elat), (lon_w, lon_e, lat_n, lat_s) = _independent_lonlat(z, row - 4, col - 4, 12, size, u, v)
    np.testing.assert_allclose(lon, elon, atol=1e-9)
    np.testing.assert_allclose(lat, elat, atol=1e-9)
    # EarthMatch's linear lat/lon mapping is measurably wrong at low zoom (the reason for EPSG:3857).
    lin_lat = lat_n + (v + 0.5) / size * (lat_s - lat_n)
    err_frac = np.max(np.abs(lin_lat - elat)) / abs(lat_n - lat_s) * 3  # fraction of the footprint span
    if z == 8:
        assert err_frac > 0.01


def read_earthmatch_single(folder, cand_path):
    """A query folder needs a photo; write one so the folder reader runs end to end."""
    import cv2

    cv2.imwrite(str(folder / "@10.0@20.0@10.0@20.0@0@100@10@X@.jpg"), np.zeros((8, 8, 3), np.uint8))
    (q,) = read_earthmatch(folder).queries
    (c,) = q.candidates
    assert c.error is None
    return c
