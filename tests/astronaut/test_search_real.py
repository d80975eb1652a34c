"""Search mode on the real AIMS photos (shared data): each photo's 3×3 surround is its basemap, the search is not
told which cell the retrieval picked, and its nadir point decides what it may reach."""

import json
import shutil

import cv2
import numpy as np
import pytest
import rasterio

from geoloc.astronaut.pipeline import run_astronaut
from geoloc.astronaut.protocol import Protocol
from geoloc.astronaut.search import SearchSettings, load_photos, run_search, search_photo
from geoloc.config.protocol import resolve_protocol
from geoloc.georef.basemap import open_basemap
from geoloc.georef.transform import affine_from_bounds
from geoloc.run.loop import RunOptions
from geoloc.sampledata import shared_data_dir


@pytest.fixture(scope="module")
def surrounds(tmp_path_factory):
    """Per real photo: (its shared folder, a folder holding photos/ and basemap.tif = its surround, meta)."""
    root = shared_data_dir()
    sets = sorted(root.glob("aims-real*")) if root is not None else []
    if not sets:
        pytest.skip("shared data (../shared/data/aims-real*) not available")
    out = tmp_path_factory.mktemp("surrounds")
    found = []
    for folder in sorted(q for s in sets for q in s.iterdir() if q.is_dir()):
        meta = json.loads((folder / "meta.json").read_text())
        rgb = cv2.cvtColor(cv2.imread(str(folder / meta["surround_image"])), cv2.COLOR_BGR2RGB)
        d = out / folder.name
        (d / "photos").mkdir(parents=True)
        T = affine_from_bounds(*meta["surround_bounds_epsg3857"], rgb.shape[1], rgb.shape[0])
        with rasterio.open(
            d / "basemap.tif",
            "w",
            driver="GTiff",
            width=rgb.shape[1],
            height=rgb.shape[0],
            count=3,
            dtype="uint8",
            crs="EPSG:3857",
            transform=T,
        ) as ds:
            ds.write(rgb.transpose(2, 0, 1))
        photo = next(p for p in folder.iterdir() if p.name.startswith("@"))
        shutil.copy(photo, d / "photos" / photo.name)
        found.append((folder, d, meta))
    return found


def _retrieval_right(folder, meta) -> bool:
    """The shared sets' notes: every aims-real-hard candidate is right; in aims-real, all but two."""
    return folder.parent.name == "aims-real-hard" or folder.name not in {"ISS062-E-140118", "ISS064-E-46242"}


def test_the_search_reaches_only_where_the_photo_can_be_and_ranks_its_centre(surrounds):
    right, in_top10 = 0, 0
    for folder, d, meta in surrounds:
        spec = load_photos(d / "photos").queries[0]
        rec = search_photo(spec, open_basemap(d / "basemap.tif"), SearchSettings(), 512)
        if _retrieval_right(folder, meta):
            right += 1
            assert rec["status"] == "localized" and rec["n_windows"] > 0, rec
            in_top10 += rec["truth_rank"] is not None and rec["truth_rank"] < 10
        else:  # the retrieval's surround lies thousands of km from the station's nadir point: out of reach
            assert rec["status"] == "not_localized" and rec["region"] is None, rec
    assert right == 7 and in_top10 >= 6


@pytest.mark.slow
def test_real_photos_on_their_surrounds_are_localized_as_often_as_with_the_given_candidate(surrounds, tmp_path):
    given = {}
    sift = resolve_protocol(Protocol, "earthmatch-aims", {"aligner": "sift"})
    for name in sorted({f.parent.name for f, _, _ in surrounds}):
        res = run_astronaut(
            shared_data_dir() / name, sift, out_dir=tmp_path / "given" / name, options=RunOptions(device="cpu")
        )
        given.update({r["mrf"]: r for r in res.records})
    searched = {}
    for folder, d, _meta in surrounds:
        res = run_search(
            d / "photos",
            d / "basemap.tif",
            sift,
            out_dir=tmp_path / "search" / folder.name,
            options=RunOptions(device="cpu"),
        )
        searched[folder.name] = res.records[0]
    ok_given = {m for m, r in given.items() if r["status"] == "localized" and r["success"]}
    ok_search = {m for m, r in searched.items() if r["status"] == "localized" and r["success"]}
    assert ok_given and len(ok_search) >= len(ok_given), (sorted(ok_given), sorted(ok_search))
    # Nothing localized in the wrong place.
    assert all(r["success"] for r in searched.values() if r["status"] == "localized")
    assert np.mean([r["n_candidates"] for r in searched.values() if r["status"] != "error"]) <= 10
