"""A placement refuses a target CRS whose area of use the footprint is far from."""

from __future__ import annotations

import pytest
from affine import Affine

from geoloc.errors import DegenerateGeometryError
from geoloc.export.placement import Placement
from tests.export.conftest import PHOTO_SIZE

#: A reference in ETRS-TM35FIN (Finland): the photo lands near lon 25°, lat 61°.
FINLAND = (Affine(10.0, 0.0, 380000.0, 0.0, -10.0, 6770000.0), "EPSG:3067")


@pytest.mark.parametrize("crs", ["EPSG:32601", "EPSG:32618"])
def test_a_target_crs_far_from_the_footprint_is_refused(dots, crs):
    _, _, H = dots
    with pytest.raises(DegenerateGeometryError, match=r"no raster: the footprint .* leaves the valid area of"):
        Placement.create(H, PHOTO_SIZE, *FINLAND, crs=crs)


@pytest.mark.parametrize("crs", [None, "EPSG:32635", "EPSG:32634", "EPSG:3857", "EPSG:4326"])
def test_a_target_crs_that_covers_the_footprint_or_its_neighbour_zone_is_used(dots, crs):
    _, _, H = dots
    placement = Placement.create(H, PHOTO_SIZE, *FINLAND, crs=crs)
    assert placement.width > 0 and placement.height > 0
