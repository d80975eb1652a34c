import csv
import shutil

import pytest
import rasterio

from geoloc.astronaut.dataset import CAMERA_FILE, load_dataset, open_candidate
from geoloc.astronaut.manifest import read_manifest, resolve_inside
from geoloc.astronaut.pipeline import run_astronaut
from geoloc.errors import InputError, PathEscapeError


def _write_csv(path, rows):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_resolve_inside_refuses_escapes(tmp_path):
    (tmp_path / "a").mkdir()
    assert resolve_inside(tmp_path, "a/x.tif") == (tmp_path / "a" / "x.tif").resolve()
    for bad in ("../x.tif", "/etc/passwd", "a/../../x.tif"):
        with pytest.raises(PathEscapeError):
            resolve_inside(tmp_path, bad)


def test_manifest_with_geotiff_candidates_runs_end_to_end(small_demo, every_candidate_protocol, sift, tmp_path):
    """A user's manifest: the demo's first query, its candidates converted to GeoTIFFs (EPSG:3857)."""
    src = load_dataset(small_demo).queries[0]
    root = tmp_path / "mine"
    (root / "rasters").mkdir(parents=True)
    shutil.copy(src.image, root / "photo.jpg")
    crows = []
    for c in src.candidates:
        opened = open_candidate(c)
        arr = opened.raster.read()
        out = root / "rasters" / f"cand{c.rank}.tif"
        with rasterio.open(
            out,
            "w",
            driver="GTiff",
            width=arr.shape[2],
            height=arr.shape[1],
            count=arr.shape[0],
            dtype=arr.dtype,
            crs="EPSG:3857",
            transform=opened.raster.transform,
        ) as ds:
            ds.write(arr)
        crows.append(
            {
                "query_id": "q1",
                "rank": c.rank,
                "raster": f"rasters/cand{c.rank}.tif",
                "footprint": c.footprint.wkt,
                "rotation_deg": c.rotation_deg,
            }
        )
    crows.append({"query_id": "q1", "rank": 9, "raster": "../outside.tif", "footprint": "", "rotation_deg": ""})
    lon, lat = src.center
    shutil.copy(small_demo / CAMERA_FILE, root / CAMERA_FILE)  # the demo's camera is not the station's
    _write_csv(
        root / "queries.csv",
        [
            {
                "query_id": "q1",
                "image": "photo.jpg",
                "center_lat": lat,
                "center_lon": lon,
                "footprint": src.footprint.wkt,
                "focal_mm": src.metadata.focal_mm,
                "tilt_deg": src.metadata.tilt_deg,
                "cloud_pct": src.metadata.cloud_pct,
            },
            {
                "query_id": "q2",
                "image": "../../etc/x.jpg",
                "center_lat": "",
                "center_lon": "",
                "footprint": "",
                "focal_mm": "",
                "tilt_deg": "",
                "cloud_pct": "",
            },
        ],
    )
    _write_csv(root / "candidates.csv", crows)
    ds = load_dataset(root)
    assert ds.kind == "manifest" and [q.query_id for q in ds.queries] == ["q1", "q2"]
    assert "escapes the dataset folder" in ds.queries[1].error
    res = run_astronaut(root, out_dir=tmp_path / "out", protocol=every_candidate_protocol, aligner=sift)
    q1 = next(r for r in res.records if r["query_id"] == "q1")
    assert q1["status"] == "localized" and q1["success"] and q1["iou"] > 0.9
    bad = next(c for c in res.related() if c["query_id"] == "q1" and c["rank"] == 9)
    assert bad["status"] == "error" and "escapes" in bad["reason"]
    assert next(r for r in res.records if r["query_id"] == "q2")["status"] == "error"


def test_manifest_structure_errors_are_fatal(tmp_path):
    _write_csv(tmp_path / "queries.csv", [{"query_id": "a", "img": "x.jpg"}])
    _write_csv(tmp_path / "candidates.csv", [{"query_id": "a", "rank": 0, "raster": "r.tif"}])
    with pytest.raises(InputError, match="missing column"):
        read_manifest(tmp_path / "queries.csv")
    _write_csv(tmp_path / "queries.csv", [{"query_id": "a", "image": "x.jpg"}, {"query_id": "a", "image": "y.jpg"}])
    with pytest.raises(InputError, match="duplicate query_id"):
        read_manifest(tmp_path / "queries.csv")


@pytest.mark.parametrize(
    "prior, value, why",
    [
        ("focal_mm", "-5", "focal_mm must be > 0, got -5.0"),
        ("tilt_deg", "200", "tilt_deg must be ≤ 90, got 200.0"),
        ("cloud_pct", "1e308", "cloud_pct must be ≤ 100, got 1e+308"),
    ],
)
def test_manifest_priors_out_of_range_are_the_querys_error_as_in_an_earthmatch_name(tmp_path, prior, value, why):
    from geoloc.astronaut.layout import parse_query_name

    _write_csv(tmp_path / "queries.csv", [{"query_id": "a", "image": "x.jpg", prior: value}])
    _write_csv(tmp_path / "candidates.csv", [{"query_id": "a", "rank": 0, "raster": "r.tif"}])
    (query,) = read_manifest(tmp_path / "queries.csv").queries
    assert query.error == f"out of range: {why}" and query.image is None
    fields = {"tilt_deg": "0", "focal_mm": "1150", "cloud_pct": "10", prior: value}
    name = f"@44.4@-93.3@44.4@-93.1@{fields['tilt_deg']}@{fields['focal_mm']}@{fields['cloud_pct']}@ISS051@.jpg"
    with pytest.raises(InputError, match=why.replace("+", r"\+")):
        parse_query_name(name)


def test_a_negative_rank_is_refused_and_a_repeated_one_is_its_querys_error(tmp_path):
    _write_csv(tmp_path / "queries.csv", [{"query_id": "a", "image": "x.jpg"}, {"query_id": "b", "image": "y.jpg"}])
    rows = [{"query_id": "a", "rank": -3, "raster": "r.tif"}, {"query_id": "a", "rank": -3, "raster": "s.tif"}]
    _write_csv(tmp_path / "candidates.csv", rows)
    with pytest.raises(InputError, match="line 2: rank must be ≥ 0"):
        read_manifest(tmp_path / "queries.csv")
    _write_csv(
        tmp_path / "candidates.csv",
        [{**r, "rank": 1} for r in rows] + [{"query_id": "b", "rank": 0, "raster": "t.tif"}],
    )
    a, b = read_manifest(tmp_path / "queries.csv").queries
    assert a.error == "candidates.csv: candidate rank 1 given more than once"
    assert b.error is None and [c.rank for c in b.candidates] == [0]  # the other query still runs
