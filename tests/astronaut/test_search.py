"""Search mode on generated photos of the Sentinel-2 basemap: windows from the physics, screening, ranks, runs."""

import dataclasses
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

from geoloc.astronaut.camera import ground_distance_km
from geoloc.astronaut.search import SearchSettings, load_photos, rank_windows, run_search, search_photo
from geoloc.cli.main import app
from geoloc.errors import ConfigError, InputError
from geoloc.georef.basemap import open_basemap
from geoloc.georef.footprint import distance_km
from geoloc.run.loop import RunOptions


def _truth(search_demo):
    return {t["mrf"]: t for t in json.loads((search_demo / "truth.json").read_text())["photos"]}


@pytest.fixture(scope="module")
def searched(search_demo):
    """Every generated photo searched with the default settings: {mrf: (spec, record)}."""
    bm = open_basemap(search_demo / "basemap.tif")
    return {
        q.query_id: (q, search_photo(q, bm, SearchSettings(), 512)) for q in load_photos(search_demo / "photos").queries
    }


def test_photo_names_carry_physics_consistent_with_the_truth(search_demo):
    photos = load_photos(search_demo / "photos")
    truth = _truth(search_demo)
    assert sorted(q.query_id for q in photos.queries) == sorted(truth)
    for q in photos.queries:
        t = truth[q.query_id]
        assert q.center == pytest.approx(tuple(t["center"]), abs=1e-5) and q.candidates == () and q.error is None
        # The nadir point lies where the station's look angle of the photo's tilt puts it.
        d = float(distance_km(*q.center, *q.metadata.nadir))
        assert d == pytest.approx(ground_distance_km(q.metadata.tilt_deg), rel=1e-3, abs=0.05)


def test_the_true_centre_is_in_the_top_ten_windows(searched, search_demo):
    truth = _truth(search_demo)
    for mrf, (spec, rec) in searched.items():
        assert rec["status"] == "localized", rec
        assert rec["truth_rank"] is not None and rec["truth_rank"] < 10, (mrf, rec["truth_rank"])
        best = rec["candidates"][rec["truth_rank"]]
        assert best["contains_centre"] is True
        # The window that holds the centre also knows the photo's turn (where the view is clear and not oblique).
        if spec.metadata.tilt_deg < 40 and spec.metadata.cloud_pct < 40:
            assert abs((best["angle_deg"] - truth[mrf]["angle_deg"] + 180) % 360 - 180) <= 15.0, (mrf, best)
        assert best["rotation_deg"] in (0, 90, 180, 270)
        assert len(rec["candidates"]) <= 10 <= rec["n_windows"] <= sum(rec["windows_per_scale"])
        assert [c["rank"] for c in rec["candidates"]] == list(range(len(rec["candidates"])))
        assert [c["score"] for c in rec["candidates"]] == sorted((c["score"] for c in rec["candidates"]), reverse=True)


def test_window_sizes_follow_the_lens(searched):
    for _spec, rec in searched.values():
        sides = rec["side_m"]
        assert sides == sorted(sides) and sides[1] == pytest.approx(
            math.sqrt(rec["prior"]["expected_area_m2"]), rel=1e-3
        )
        for c in rec["candidates"]:
            assert c["side_m"] in sides


def test_kept_windows_do_not_cover_the_same_ground_twice(searched):
    for _, rec in searched.values():
        cands = rec["candidates"]
        for i, a in enumerate(cands):
            for b in cands[:i]:
                d = 1000.0 * float(distance_km(*a["centre"], *b["centre"]))
                assert d >= 0.5 * max(a["side_m"], b["side_m"]) * 0.99


def test_ground_out_of_reach_gives_no_windows(search_demo):
    bm = open_basemap(search_demo / "basemap.tif")
    spec = load_photos(search_demo / "photos").queries[0]
    # A nadir point 2,000 km away: beyond what a 50° look angle reaches.
    far = dataclasses.replace(
        spec, metadata=dataclasses.replace(spec.metadata, nadir=(spec.center[0] + 25.0, spec.center[1]))
    )
    rec = search_photo(far, bm, SearchSettings(), 512)
    assert rec["status"] == "not_localized" and rec["candidates"] == [] and "reach" in rec["reason"]
    # The same photo with a 70° maximum look angle, told it looked straight down: still out of reach.
    rec = search_photo(
        dataclasses.replace(far, metadata=dataclasses.replace(far.metadata, tilt_deg=0.0)),
        bm,
        SearchSettings(max_tilt_deg=70.0, tilt_tolerance_deg=5.0),
        512,
    )
    assert rec["status"] == "not_localized"


def test_missing_metadata_and_the_window_bound_are_reported(search_demo):
    bm = open_basemap(search_demo / "basemap.tif")
    spec = load_photos(search_demo / "photos").queries[0]
    rec = search_photo(
        dataclasses.replace(spec, metadata=dataclasses.replace(spec.metadata, nadir=None)), bm, SearchSettings(), 512
    )
    assert rec["status"] == "error" and "nadir" in rec["reason"]
    rec = search_photo(
        dataclasses.replace(spec, metadata=dataclasses.replace(spec.metadata, focal_mm=None)), bm, SearchSettings(), 512
    )
    assert rec["status"] == "error" and "focal" in rec["reason"]
    rec = search_photo(spec, bm, SearchSettings(max_windows=5), 512)
    assert rec["status"] == "error" and "max_windows 5" in rec["reason"] and sum(rec["windows_per_scale"]) == 0
    with pytest.raises(ConfigError):
        SearchSettings(overlap=1.0)


def test_rank_windows_suppresses_neighbours_and_ranks_the_truth():
    from geoloc.astronaut.search import _Windows

    x = np.array([0.0, 100.0, 1000.0, 2000.0, 3000.0])
    w = _Windows(
        x=x,
        y=np.zeros(5),
        side_m=np.full(5, 1000.0),
        score=np.array([0.9, 0.8, 0.7, 0.6, 0.5]),
        angle_deg=np.zeros(5),
        scale=np.ones(5),
    )
    kept, rank = rank_windows(w, (1.0, 1.0), 2, 0.5, truth=(3100.0, 0.0))
    assert kept == [0, 2] and rank == 3  # window 1 lies within half a side of window 0
    kept, rank = rank_windows(w, (1.0, 1.0), 10, 0.5, truth=(9000.0, 0.0))
    assert kept == [0, 2, 3, 4] and rank is None


def test_search_run_verifies_the_top_windows_and_resumes(search_demo, tmp_path, small_protocol, validate_spec):
    photos = load_photos(search_demo / "photos")
    two = dataclasses.replace(photos, queries=photos.queries[:2])
    settings = SearchSettings(top_k=3)
    res = run_search(
        two,
        search_demo / "basemap.tif",
        out_dir=tmp_path,
        settings=settings,
        protocol=small_protocol.replace(aligner="sift"),
        options=RunOptions(device="cpu"),
    )
    for rec in res.records:
        assert rec["status"] == "localized" and rec["success"] is True, rec
        assert rec["n_candidates"] == 3 and rec["localizable"] is True
    cands = res.related()
    assert sorted({c["rank"] for c in cands}) == [0, 1, 2]
    search_log = [json.loads(line) for line in (tmp_path / "search" / "search.jsonl").read_text().splitlines()]
    assert [r["query_id"] for r in search_log] == [q.query_id for q in two.queries]
    for r in search_log:
        validate_spec(r, "astronaut-search-record")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["search"]["recall_at"]["3"] == 1.0 and summary["search"]["photos"] == 2
    assert json.loads((tmp_path / "search" / "summary.json").read_text())["with_truth"] == 2
    seen = []
    again = run_search(
        two,
        search_demo / "basemap.tif",
        out_dir=tmp_path,
        settings=settings,
        protocol=small_protocol.replace(aligner="sift"),
        options=RunOptions(resume=True, device="cpu", progress=lambda k, s: seen.append(s)),
    )
    assert seen == ["finished earlier"] * 2 and again.records == res.records
    assert len((tmp_path / "search" / "search.jsonl").read_text().splitlines()) == 2
    with pytest.raises(InputError, match="cannot resume"):
        run_search(
            two,
            search_demo / "basemap.tif",
            out_dir=tmp_path,
            settings=SearchSettings(top_k=4),
            protocol=small_protocol.replace(aligner="sift"),
            options=RunOptions(resume=True, device="cpu"),
        )


def test_search_on_an_xyz_tile_folder(search_demo, tmp_path):
    """The basemap cut into Web-Mercator tiles (zoom 14, JPEG): the search finds the photos there too."""
    import cv2
    import rasterio
    from rasterio.warp import Resampling, reproject

    from geoloc.georef.crs import to_wgs84
    from geoloc.georef.transform import xyz_tile_affine

    z = 14
    with rasterio.open(search_demo / "basemap.tif") as src:
        lon, lat = to_wgs84(src.crs, [src.bounds.left, src.bounds.right], [src.bounds.top, src.bounds.bottom])
        n = 2**z
        x0, x1 = (int((v + 180) / 360 * n) for v in lon)
        y0, y1 = (int((1 - math.asinh(math.tan(math.radians(v))) / math.pi) / 2 * n) for v in lat)
        for x in range(x0, x1 + 1):
            for y in range(y0, y1 + 1):
                tile = np.zeros((3, 256, 256), np.uint8)
                reproject(
                    src.read(),
                    tile,
                    src_transform=src.transform,
                    src_crs=src.crs,
                    src_nodata=0,
                    dst_transform=xyz_tile_affine(z, y, x, 1, 1, 256, 256),
                    dst_crs="EPSG:3857",
                    dst_nodata=0,
                    resampling=Resampling.bilinear,
                )
                if tile.any():
                    (tmp_path / "tiles" / str(z) / str(x)).mkdir(parents=True, exist_ok=True)
                    cv2.imwrite(
                        str(tmp_path / "tiles" / str(z) / str(x) / f"{y}.jpg"),
                        cv2.cvtColor(tile.transpose(1, 2, 0), cv2.COLOR_RGB2BGR),
                    )
    bm = open_basemap(tmp_path / "tiles", tmp_path / "vrt")
    for spec in load_photos(search_demo / "photos").queries[:2]:
        rec = search_photo(spec, bm, SearchSettings(), 512)
        assert rec["truth_rank"] is not None and rec["truth_rank"] < 10, rec["truth_rank"]
        assert rec["candidates"][0]["raster"].endswith(f"basemap-z{z}.vrt")


def test_cli_search_mode(search_demo, tmp_path):
    runner = CliRunner()
    out = tmp_path / "run"
    res = runner.invoke(
        app,
        [
            "astronaut",
            "--queries",
            str(search_demo / "photos"),
            "--basemap",
            str(search_demo / "basemap.tif"),
            "--top-k",
            "1",
            "--limit",
            "1",
            "--aligner",
            "orb",
            "--out",
            str(out),
            "--format",
            "json",
        ],
    )
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert summary["queries"] == 1 and summary["search"]["search"]["top_k"] == 1
    assert summary["search"]["photos"] == 1 and (out / "search" / "search.jsonl").is_file()
    res = runner.invoke(app, ["astronaut", "--basemap", str(search_demo / "basemap.tif"), "--out", str(out)])
    assert res.exit_code == 2 and "--queries" in res.output


def test_search_run_on_dask_gives_the_serial_run(search_demo, tmp_path, small_protocol):
    from geoloc.run.parallel import open_executor

    photos = load_photos(search_demo / "photos")
    two = dataclasses.replace(photos, queries=photos.queries[:2])
    kw = dict(settings=SearchSettings(top_k=2), protocol=small_protocol.replace(aligner="orb"))
    serial = run_search(
        two, search_demo / "basemap.tif", out_dir=tmp_path / "serial", options=RunOptions(device="cpu"), **kw
    )
    with open_executor(workers=2, timeout_s=120) as ex:
        options = RunOptions(device="cpu", executor=ex)
        dask = run_search(two, search_demo / "basemap.tif", out_dir=tmp_path / "dask", options=options, **kw)

    def strip(rows):
        return [{k: v for k, v in r.items() if k not in ("seconds", "aligner_s")} for r in rows]

    def log(d):
        rows = [json.loads(line) for line in (d / "search" / "search.jsonl").read_text().splitlines()]
        return strip(sorted(rows, key=lambda r: r["query_id"]))  # the log is in completion order

    assert log(tmp_path / "dask") == log(tmp_path / "serial")
    assert strip(dask.records) == strip(serial.records)


def test_photos_from_a_manifest_without_candidates(search_demo, tmp_path):
    import shutil

    spec = load_photos(search_demo / "photos").queries[0]
    meta = spec.metadata
    shutil.copy(spec.image, tmp_path / "p.jpg")
    (tmp_path / "queries.csv").write_text(
        "query_id,image,center_lat,center_lon,focal_mm,tilt_deg,nadir_lat,nadir_lon,date\n"
        f"q1,p.jpg,{spec.center[1]},{spec.center[0]},{meta.focal_mm},{meta.tilt_deg},{meta.nadir[1]},{meta.nadir[0]},"
        "2020-10-21\n"
    )
    photos = load_photos(tmp_path)
    (q,) = photos.queries
    assert (
        q.error is None and q.candidates == () and q.metadata.nadir == pytest.approx(meta.nadir) and q.date.year == 2020
    )
    rec = search_photo(q, open_basemap(search_demo / "basemap.tif"), SearchSettings(), 512)
    assert rec["status"] == "localized" and rec["truth_rank"] is not None and rec["truth_rank"] < 10
    # Without --basemap the same manifest still needs candidates.
    from geoloc.astronaut.dataset import load_dataset

    with pytest.raises(InputError, match="candidates.csv"):
        load_dataset(tmp_path)


def test_a_photos_id_does_not_depend_on_how_many_photos_the_folder_holds(search_demo, tmp_path):
    import shutil

    photos = sorted((search_demo / "photos").iterdir())
    many = {q.image.name: q.query_id for q in load_photos(search_demo / "photos").queries}
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(photos[0], alone / photos[0].name)
    (query,) = load_photos(alone).queries
    assert query.query_id == many[photos[0].name] and query.error is None


def test_the_search_demo_replaces_its_folder_whole(tmp_path):
    from geoloc.demo.astronaut_search import generate_search_demo

    folder = tmp_path / "demo"
    folder.mkdir()
    (folder / "stray.txt").write_text("from an older set")
    generate_search_demo(folder, n_photos=1, photo_size=128)
    assert sorted(p.name for p in folder.iterdir()) == ["basemap.tif", "photos", "truth.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["demo"]  # built in a staging folder renamed into place
    assert len(list((folder / "photos").iterdir())) == 1
