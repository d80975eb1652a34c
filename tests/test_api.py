"""The public API: the README's Python example runs as written, and each call gives the known answer."""

import math
import re
from pathlib import Path

import pytest

import geoloc
from geoloc.errors import InputError

README = Path(__file__).resolve().parent.parent / "README.md"


def _readme_example() -> str:
    text = README.read_text(encoding="utf-8")
    library = text[text.index("## Library") :]
    return re.search(r"```python\n(.*?)```", library, re.S).group(1)


def _metres(a, b) -> float:
    dlat = math.radians(b[1] - a[1])
    dlon = math.radians(b[0] - a[0]) * math.cos(math.radians(a[1]))
    return 6_371_000.0 * math.hypot(dlat, dlon)


def test_the_readme_example_runs_and_places_what_it_says(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # it writes its demo data under out/
    ns: dict = {}
    exec(compile(_readme_example(), "README.md", "exec"), ns)
    band = ns["band"]
    truth = tuple(float(x) for x in band.pixel_to_lonlat(999.5, 899.5))  # the centre of the photo's window
    assert ns["loc"].status == "localized" and _metres(ns["loc"].footprint.center, truth) < 20
    assert ns["frame"].status == "localized" and _metres(ns["frame"].placement.centre_lonlat, truth) < 20
    record = ns["out"].record
    assert record["status"] == "localized" and record["success"] and 0.99 <= record["p_correct"] <= 1


def test_the_api_is_reexported_at_the_top():
    from geoloc import api

    assert geoloc.align is api.align and geoloc.localize_frame is api.localize_frame
    assert set(geoloc.__all__) >= {"align", "localize_photo", "localize_frame"}
    with pytest.raises(AttributeError):
        geoloc.no_such_function  # noqa: B018


def test_localize_photo_refuses_a_photo_without_candidates(tmp_path):
    photo = tmp_path / "photo.jpg"
    photo.write_bytes(b"")
    with pytest.raises(InputError, match="needs its candidates"):
        geoloc.localize_photo(photo)


def test_a_photo_s_metadata_reaches_its_query(tmp_path, monkeypatch):
    from geoloc import api

    seen = []
    monkeypatch.setattr(api, "verify_query", lambda spec, *a: seen.append(spec))
    photo, candidates = tmp_path / "photo.jpg", [tmp_path / "a.tif", tmp_path / "b.tif"]
    meta = geoloc.PhotoMetadata(focal_mm=400.0, tilt_deg=20.0, cloud_pct=10.0, nadir=(8.0, 47.0))
    geoloc.localize_photo(photo, candidates, metadata=meta, rotation_hints=[0, 90], aligner="sift")
    (spec,) = seen
    assert spec.metadata == meta
    assert [(c.path, c.rotation_deg) for c in spec.candidates] == [(candidates[0], 0), (candidates[1], 90)]
    assert geoloc.PhotoMetadata() == geoloc.PhotoMetadata(None, None, None, None)  # nothing recorded
