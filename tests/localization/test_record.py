import json
from pathlib import Path

import numpy as np
import pytest

from geoloc.georef.transform import Georeference
from geoloc.localization.record import REASON_CODES, PlacedFit, Status, distance_m, placed_fields, status_fields

SPECS = Path(__file__).resolve().parents[2] / "data_specs"


def test_the_common_schema_holds_the_one_status_vocabulary():
    schema = json.loads((SPECS / "record-common.schema.json").read_text())
    assert schema["properties"]["status"]["enum"] == list(Status)
    assert schema["properties"]["reason_code"]["enum"] == [None, *REASON_CODES]
    for rule in schema["allOf"]:
        status = rule["if"]["properties"]["status"]["const"]
        codes = rule["then"]["properties"]["reason_code"]["enum"]
        assert codes == ([None] if status == "localized" else [c for c, s in REASON_CODES.items() if s == status])
    assert all(c == c.lower() and "-" not in c for c in [*Status, *REASON_CODES])


def test_status_fields_refuse_a_code_of_another_status():
    assert status_fields(Status.LOCALIZED) == {"status": "localized", "reason_code": None, "reason": ""}
    assert status_fields(Status.SKIPPED, "no_gps", "no GPS")["reason"] == "no GPS"
    assert status_fields("skipped", "no_gps")["status"] is Status.SKIPPED  # a record's string is one of them
    for status, code in (
        ("localized", "no_gps"),
        ("skipped", "corrupt_frame"),
        ("error", None),
        ("valid", None),
        ("skipped", "no-gps"),
    ):
        with pytest.raises(ValueError, match="record vocabulary"):
            status_fields(status, code)


def test_placed_fields_measure_the_centre_error_in_metres(s2_pair):
    ref = s2_pair["reference_raster"]
    pts = np.array([[10.0, 10.0], [200.0, 20.0], [30.0, 180.0], [220.0, 210.0], [120.0, 90.0]])
    fit = PlacedFit(np.eye(3), pts, pts + 0.3, (256, 256), Georeference(ref.transform, ref.crs))
    out = placed_fields(fit, centre=(10.0, 50.0), truth=(10.001, 50.0))
    assert out["centre"] == [10.0, 50.0]
    assert out["centre_error_m"] == pytest.approx(distance_m((10.0, 50.0), (10.001, 50.0)))
    assert 71.0 < out["centre_error_m"] < 72.0  # 0.001° of longitude at 50° N
    assert "uncertainty_m" in out and "export" not in out
