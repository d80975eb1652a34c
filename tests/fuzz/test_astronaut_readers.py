"""Fuzzed astronaut inputs: AIMS/EarthMatch file names, query folders, CSV manifests (with ``..`` and absolute
paths), and whole runs on fuzzed manifests. Each input gives a clear GeolocError or a valid result; a run gives
every query a record and writes nothing outside its output folder."""

import csv
import math
from pathlib import Path

import numpy as np
import pytest
from fuzzing import FUZZ, clean_call, snapshot, written
from hypothesis import given
from hypothesis import strategies as st

from geoloc.astronaut import layout
from geoloc.astronaut.dataset import load_dataset, read_query_folder
from geoloc.errors import GeolocError
from geoloc.run.loop import RunOptions

# Number-like fields: valid, signed, exponent, overflow, and not numbers at all.
NUMBER = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(
        ["", "nan", "inf", "-inf", "1e999", "-1e999", "1e-999", "91", "-181", "0x10", "1.5.2", "+", "١٢", " 12", "12 "]
    ),
    st.text(max_size=6),
)
#: File-name text: what a file system allows in one name (no "/" and no NUL), short enough for any.
NAME_TEXT = st.text(st.characters(blacklist_characters="/\x00", blacklist_categories=("Cs",)), max_size=12)


def _query_name(fields, mrf, ext):
    return "@" + "@".join(fields) + f"@{mrf}@{ext}"


#: Mostly plausible coordinates, sometimes anything: most generated names then get past the pattern.
FIELD = st.one_of(st.floats(-90, 90).map(repr), st.integers(-180, 180).map(str), NUMBER)


@FUZZ
@given(
    st.one_of(
        st.text(max_size=80),
        st.builds(
            _query_name,
            st.lists(FIELD, min_size=5, max_size=9),
            NAME_TEXT,
            st.sampled_from([".jpg", ".JPG", ".png", ".tif", "", ".jpg.exe"]),
        ),
        st.builds(_query_name, st.lists(FIELD, min_size=7, max_size=7), NAME_TEXT, st.just(".jpg")),
    )
)
def test_query_name_parser(name):
    q = clean_call(layout.parse_query_name, name)
    if isinstance(q, GeolocError):
        return
    assert math.isfinite(q.lat) and math.isfinite(q.lon) and abs(q.lat) <= 90 and abs(q.lon) <= 180, q
    values = (q.nadir_lat, q.nadir_lon, q.tilt_deg, q.focal_mm, q.cloud_pct)
    assert all(isinstance(v, float) and not math.isnan(v) for v in values), q


@pytest.mark.parametrize(
    "name",
    [
        "@1@2@3@4@1e999@50@6@x@.jpg",
        "@1@2@3@4@10@1e999@6@x@.jpg",
        "@1@2@3@400@10@50@6@x@.jpg",
        "@1@2@-95@4@10@50@6@x@.jpg",
    ],
)
def test_rejects_query_name_out_of_range_values(name):
    q = clean_call(layout.parse_query_name, name)
    assert isinstance(q, GeolocError)


def _candidate_name(rank, rot, corners, z, row, col, year, tail, ext):
    return (
        f"pred_{rank}__big_img__rot{rot}__@"
        + "".join(f"{c}@" for c in corners)
        + f"{z}_{row}_{col}@{year}@{corners[0]}@{corners[1]}@{corners[2]}@{tail}@{ext}"
    )


CANDIDATE_NAME = st.builds(
    _candidate_name,
    st.integers(0, 10**4),
    st.sampled_from([0, 90, -90, 180, 270, 45, 360, 99999]),
    st.lists(NUMBER, min_size=8, max_size=8),
    st.integers(0, 5000),
    st.integers(0, 10**12),
    st.integers(0, 10**12),
    st.integers(0, 99999),
    st.sampled_from(["0", "", "x"]),
    st.sampled_from([".jpg", ".png", ".tif"]),
)


@FUZZ
@given(st.one_of(CANDIDATE_NAME, st.text(max_size=80).map(lambda t: "pred_" + t)))
def test_candidate_name_parser_and_georeference(name):
    c = clean_call(layout.parse_candidate_name, name)
    if isinstance(c, GeolocError):
        return
    assert c.rotation_deg % 90 == 0
    if isinstance(clean_call(c.check_corners), GeolocError):
        return
    bounds = clean_call(c.surround_bounds_3857)
    if not isinstance(bounds, GeolocError):
        assert all(math.isfinite(b) for b in bounds)


@FUZZ
@given(
    names=st.lists(
        st.one_of(CANDIDATE_NAME, NAME_TEXT.map(lambda t: f"@{t}@.jpg"), NAME_TEXT.map(lambda t: f"pred_{t}.jpg")),
        max_size=4,
        unique=True,
    ),
    content=st.binary(max_size=64),
)
def test_query_folder_reader_never_raises(tmp_path_factory, names, content):
    folder = tmp_path_factory.mktemp("q")
    for n in names:
        if len(n.encode("utf-8", "surrogatepass")) <= 255 and n not in (".", "..") and not {"/", "\x00"} & set(n):
            (folder / n).write_bytes(content)
    before = snapshot(folder)
    spec = clean_call(read_query_folder, folder)
    assert not isinstance(spec, GeolocError)  # a folder's problems go on its items, never raise
    assert spec.error or spec.image is not None
    for c in spec.candidates:
        assert c.error or c.name is not None
    assert written(before, snapshot(folder)) == []


# ------------------------------------------------------------------------------------------------ manifest
#: Paths a manifest may hold: fine, missing, escaping with "..", absolute (inside and outside the root).
def _paths(root_marker: str):
    return st.one_of(
        st.sampled_from(
            [
                "photo.jpg",
                "sub/photo.jpg",
                "cand.tif",
                "missing.jpg",
                "",
                ".",
                "sub",
                "../outside.jpg",
                "sub/../../outside.jpg",
                "../../etc/passwd",
                "/etc/passwd",
                "a\x00b.jpg",
                f"{root_marker}/photo.jpg",
                f"{root_marker}/../outside.jpg",
                "~/x.jpg",
                "photo.jpg/..",
                "C:\\x.jpg",
                "\\\\server\\share\\x.jpg",
            ]
        ),
        NAME_TEXT,
    )


ROOT = "<ROOT>"  # replaced by the manifest folder (absolute paths that stay inside, or leave through "..")
QUERY_IDS = st.one_of(
    st.sampled_from(["q1", "../../../evil", f"{ROOT}/../evil", "..", ".", "/", "sub/q", "a\\b", ""]), NAME_TEXT
)
CELL = st.one_of(
    NUMBER,
    st.sampled_from(
        [
            "POLYGON((0 0, 1 0, 1 1, 0 1, 0 0))",
            "POLYGON((0 0, 1 1, 1 0, 0 1, 0 0))",
            "POINT(0 0)",
            "POLYGON((0 0, 500 0, 500 1, 0 0))",
            "POLYGON EMPTY",
            "POLYGON((",
            "\"",
            "a,b",
            "x\ny",
        ]
    ),
)


def _query_row(qid, image, lat, lon, fp, focal):
    return {"query_id": qid, "image": image, "center_lat": lat, "center_lon": lon, "footprint": fp, "focal_mm": focal}


QUERY_ROWS = st.lists(st.builds(_query_row, QUERY_IDS, _paths(ROOT), CELL, CELL, CELL, CELL), min_size=1, max_size=4)
CAND_ROWS = st.lists(
    st.fixed_dictionaries(
        {"query_id": QUERY_IDS, "rank": NUMBER, "raster": _paths(ROOT), "footprint": CELL, "rotation_deg": NUMBER}
    ),
    max_size=4,
)


def _write_rows(path: Path, rows: list[dict], root: Path, fields) -> None:
    with open(path, "w", newline="", encoding="utf-8", errors="surrogatepass") as fh:
        w = csv.DictWriter(fh, fieldnames=fields)
        w.writeheader()
        for r in rows:
            w.writerow({k: str(v).replace(ROOT, str(root)) for k, v in r.items()})


def _manifest(base: Path, qrows, crows) -> Path:
    """``base/outside.jpg`` (a real file outside the dataset) and ``base/data/`` with the manifest."""
    import cv2

    root = base / "data"
    (root / "sub").mkdir(parents=True)
    img = np.random.default_rng(0).integers(0, 255, (64, 64, 3), dtype=np.uint8)
    for p in (base / "outside.jpg", root / "photo.jpg", root / "sub" / "photo.jpg"):
        cv2.imwrite(str(p), img)
    import rasterio
    from rasterio.transform import from_origin

    with rasterio.open(
        root / "cand.tif",
        "w",
        driver="GTiff",
        width=64,
        height=64,
        count=3,
        dtype="uint8",
        crs="EPSG:3857",
        transform=from_origin(1.2e7, 4.0e6, 100.0, 100.0),
    ) as ds:
        ds.write(np.moveaxis(img, 2, 0))
    _write_rows(
        root / "queries.csv", qrows, root, ["query_id", "image", "center_lat", "center_lon", "footprint", "focal_mm"]
    )
    _write_rows(root / "candidates.csv", crows, root, ["query_id", "rank", "raster", "footprint", "rotation_deg"])
    return root


def _inside(path, root: Path) -> bool:
    return path is None or Path(path).resolve().is_relative_to(root.resolve())


def _check_dataset(ds, root: Path) -> None:
    for q in ds.queries:
        assert _inside(q.image, root), f"query {q.query_id!r} reads {q.image} outside the dataset"
        assert q.error is None or q.error.strip()
        for c in q.candidates:
            assert _inside(c.path, root), f"candidate {c.rank} reads {c.path} outside the dataset"


@FUZZ
@given(qrows=QUERY_ROWS, crows=CAND_ROWS)
def test_manifest_reader(tmp_path_factory, qrows, crows):
    base = tmp_path_factory.mktemp("m")
    root = _manifest(base, qrows, crows)
    before = snapshot(base)
    ds = clean_call(load_dataset, root / "queries.csv")
    if not isinstance(ds, GeolocError):
        _check_dataset(ds, root)
        for q, row in zip(ds.queries, qrows):
            image = row["image"].replace(ROOT, str(root))
            if image and "\x00" not in image and not _inside(root / image, root):
                assert q.error and "escapes the dataset folder" in q.error
    assert written(before, snapshot(base)) == []


@FUZZ
@given(text=st.text(max_size=300), header=st.booleans(), which=st.sampled_from(["queries.csv", "candidates.csv"]))
def test_manifest_text(tmp_path_factory, text, header, which):
    """Random text (quotes, separators, line breaks, NUL) as one of the two CSV files, with or without a header."""
    base = tmp_path_factory.mktemp("b")
    root = _manifest(base, [_query_row("q1", "photo.jpg", "", "", "", "")], [])
    head = ("query_id,image\n" if which == "queries.csv" else "query_id,rank,raster\n") if header else ""
    (root / which).write_text(head + text, encoding="utf-8", errors="surrogatepass")
    ds = clean_call(load_dataset, root / "queries.csv")
    if not isinstance(ds, GeolocError):
        _check_dataset(ds, root)


# Cases the properties above once found failing, kept as fixed regressions.
@pytest.mark.parametrize("column", ["image", "raster"])
def test_rejects_nul_in_manifest_path(tmp_path, column):
    qrows = [_query_row("q1", "a\x00b.jpg" if column == "image" else "photo.jpg", "", "", "", "")]
    crows = [
        {
            "query_id": "q1",
            "rank": 0,
            "raster": "a\x00b.tif" if column == "raster" else "photo.jpg",
            "footprint": "",
            "rotation_deg": "",
        }
    ]
    ds = clean_call(load_dataset, _manifest(tmp_path, qrows, crows) / "queries.csv")
    assert not isinstance(ds, GeolocError) and (ds.queries[0].error or ds.queries[0].candidates[0].error)


# --------------------------------------------------------------------------------------------- whole runs
@pytest.fixture(scope="module")
def sift_small():
    import dataclasses

    from geoloc.astronaut.protocol import load_protocol
    from geoloc.localization.cascade import AlignerChain

    p = load_protocol("earthmatch-aims")
    p = dataclasses.replace(p, coregistration=p.coregistration.replace(image_size=128))
    return p, AlignerChain.from_spec("sift", p.aligners)


@st.composite
def readable_manifests(draw):
    """Manifests the reader accepts as a whole (unique ids, integer ranks, no orphan candidates): the fuzz
    goes into the items, so the run itself is exercised."""
    qrows = draw(
        st.lists(
            st.builds(_query_row, QUERY_IDS.filter(bool), _paths(ROOT), CELL, CELL, CELL, CELL),
            min_size=1,
            max_size=3,
            unique_by=lambda r: r["query_id"],
        )
    )
    ids = [r["query_id"] for r in qrows]
    crows = draw(
        st.lists(
            st.fixed_dictionaries(
                {
                    "query_id": st.sampled_from(ids),
                    "rank": st.integers(0, 9).map(str),
                    "raster": st.one_of(st.just("cand.tif"), _paths(ROOT)),
                    "footprint": CELL,
                    "rotation_deg": st.one_of(st.sampled_from(["", "0", "90", "180"]), NUMBER),
                }
            ),
            max_size=4,
        )
    )
    return qrows, crows


@FUZZ
@given(manifest=readable_manifests())
def test_runs_on_fuzzed_manifests_write_only_inside_out(tmp_path_factory, sift_small, manifest):
    from geoloc.astronaut.pipeline import run_astronaut

    qrows, crows = manifest
    protocol, aligner = sift_small
    base = tmp_path_factory.mktemp("r")
    root = _manifest(base, qrows, crows)
    ds = clean_call(load_dataset, root / "queries.csv")
    if isinstance(ds, GeolocError):
        assert "\x00" in str(qrows) or "line" in ds.message, ds  # only NUL or a CSV-level problem refuses it all
        return
    out = base / "runs" / "out"
    before = snapshot(base)
    res = clean_call(
        run_astronaut, ds, out_dir=out, protocol=protocol, aligner=aligner, options=RunOptions(plot_dir=out / "plots")
    )
    assert not isinstance(res, GeolocError), res
    assert sorted(r["query_id"] for r in res.records) == sorted(q.query_id for q in ds.queries)
    for r in res.records:
        assert r["status"] in ("localized", "not_localized", "error") and (r["status"] == "localized" or r["reason"])
    outside = [p for p in written(before, snapshot(base)) if not Path(p).is_relative_to(out)]
    assert outside == [], f"written outside the output folder: {outside}"
