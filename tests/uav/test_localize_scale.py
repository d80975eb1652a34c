"""UAV scale normalization: the frame's footprint in tile pixels from altitude and field of view, and a frame
seen at 3× the tile's resolution localized once resampled."""

import math

import numpy as np
import pytest
from affine import Affine

from geoloc.aligners.classical import SiftAligner
from geoloc.config.match import MatchSettings
from geoloc.georef.crs import to_wgs84
from geoloc.georef.raster import GeoRaster
from geoloc.georef.transform import pixel_to_crs
from geoloc.localization import AcceptancePolicy, FixedRule
from geoloc.localization.record import Status
from geoloc.synthetic import PairCase, corner_error, make_pair
from geoloc.uav.frames import Pose
from geoloc.uav.localize import LocalizeConfig, footprint_side_px, localize_frame
from geoloc.uav.tiles import Tile


def _tile(image, gsd_m=1.0, crs="EPSG:32633"):
    return Tile("t", GeoRaster.from_array(image[None], Affine(gsd_m, 0, 500000, 0, -gsd_m, 4000000), crs))


def test_footprint_side_from_altitude_and_field_of_view():
    tile = _tile(np.zeros((64, 64), np.uint8), gsd_m=0.5)
    # 100 m up with a 90° field of view sees 200 m of ground: 400 px of 0.5 m; a 4:3 frame's square-equivalent side.
    assert footprint_side_px(tile, 45.0, 100.0, 90.0, (400, 400)) == pytest.approx(400.0)
    assert footprint_side_px(tile, 45.0, 100.0, 90.0, (400, 300)) == pytest.approx(400.0 * math.sqrt(0.75))
    assert footprint_side_px(tile, 45.0, None, 90.0, (400, 400)) is None
    assert footprint_side_px(tile, 45.0, 100.0, 0.0, (400, 400)) is None
    merc = _tile(np.zeros((64, 64), np.uint8), gsd_m=0.5, crs="EPSG:3857")
    # Web-Mercator metres are 1/cos(lat) ground metres: at 60° a pixel of 0.5 m covers 0.25 m of ground.
    assert footprint_side_px(merc, 60.0, 100.0, 90.0, (400, 400)) == pytest.approx(800.0)


def test_a_frame_at_three_times_the_tile_resolution_localizes_once_resampled():
    pair = make_pair(PairCase("zoom3", rotation_deg=5.0, scale=3.0), 480)  # the frame covers a third of the crop
    tile = _tile(pair.reference)
    lon, lat = to_wgs84(tile.raster.crs, *pixel_to_crs(tile.raster.transform, 239.5, 239.5))  # the crop centre
    cfg = LocalizeConfig(crop_size=480, fov_deg=90.0)
    policy = AcceptancePolicy(FixedRule(min_inliers=10, min_matches=50, min_inlier_ratio=0.3))
    # 80 m up with a 90° field of view: 160 m of ground, a third of the 480 m crop.
    loc = localize_frame(
        np.ascontiguousarray(pair.query), tile, Pose(lon, lat, alt=80.0), SiftAligner(), cfg, MatchSettings(), policy
    )
    assert loc.scale == pytest.approx(1 / 3, rel=1e-6)
    assert loc.status == Status.LOCALIZED, loc.reason
    assert corner_error(loc.H, pair.H, pair.query_size).max() < 3.0
