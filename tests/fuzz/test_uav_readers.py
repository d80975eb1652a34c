"""Fuzzed UAV inputs: xlsx workbooks (random bytes, corrupted files, random cells), UAV-VisLoc CSVs, GPS values
(NaN, infinite, out of range, not numbers) from tables and EXIF, frame images. Readers give a clear GeolocError or
a region; every frame then gets a record with a status and a reason, and nothing is written."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest
from fuzzing import FUZZ, clean_call, snapshot, written
from hypothesis import given
from hypothesis import strategies as st

from geoloc.errors import GeolocError
from geoloc.localization.record import Status
from geoloc.run.atomicio import jsonable
from geoloc.uav import exif
from geoloc.uav.localize import LocalizeConfig, read_frame
from geoloc.uav.pipeline import process_frame
from geoloc.uav.protocol import UavProtocol
from geoloc.uav.release import POSE_COLUMNS, read_region, read_xlsx
from geoloc.uav.tiles import TABLE_FORMAT

#: The miniature region's tile corners (lat/lon) and a GPS position inside it.
TL_LAT, TL_LON, BR_LAT, BR_LON = 36.15, 113.80, 36.14, 113.81
INSIDE = (113.805, 36.145)
IDS = (7012, 7013, 7014)
PROTOCOL = UavProtocol(
    aligner="sift", localize=LocalizeConfig(crop_size=96), acceptance=UavProtocol().acceptance.replace(min_matches=50)
)

GPS_VALUE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([INSIDE[0], INSIDE[1], 113.8, 36.15, 91.0, -181.0, 1e308, -0.0, 0]),
    st.none(),
    st.booleans(),
    st.text(max_size=6),
    st.sampled_from(["36.145", "113,805", "N36.1", ""]),
)
ID_VALUE = st.one_of(
    st.sampled_from(IDS),
    st.sampled_from([7012.0, 7012.5, "DSC07013", "DSC07014.jpg", "x", "", None, True, -1, 10**20, float("nan")]),
)


@pytest.fixture(scope="module")
def base(tmp_path_factory, s2_path):
    """Real pixels for a tile (200² px) and three frames (64² px crops of it)."""
    from geoloc.georef.raster import GeoRaster
    from geoloc.imaging import prepare_image

    gray = prepare_image(GeoRaster.open(s2_path).crop(500, 500, 200, 200)).image
    rgb = np.repeat(gray[..., None], 3, axis=2)
    return Pixels({"tile": rgb, "frames": [rgb[60 + 10 * i : 124 + 10 * i, 60:124] for i in range(3)]})


class Pixels(dict):
    def __repr__(self) -> str:  # keeps hypothesis' failure reports readable
        return "<tile and frame pixels>"


@pytest.fixture(scope="module")
def sift():
    from geoloc.aligners.classical import SiftAligner

    return SiftAligner()


def _jpg(path: Path, rgb, gps=None) -> Path:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(rgb).save(path, quality=92, **({"exif": gps} if gps is not None else {}))
    return path


def _xlsx(path: Path, header, rows) -> Path:
    import openpyxl

    wb = openpyxl.Workbook()
    ws = wb.active
    from openpyxl.cell.cell import ILLEGAL_CHARACTERS_RE

    ws.append(list(header))
    for r in rows:  # a cell cannot hold control characters: openpyxl refuses to write them
        ws.append([ILLEGAL_CHARACTERS_RE.sub("", v) if isinstance(v, str) else v for v in r])
    wb.save(path)
    return path


def _region(folder: Path, base, pose_rows=None, header=POSE_COLUMNS, pxgt_rows=None, exifs=None) -> Path:
    """A UAVLoc-M3 miniature: one tile with its tiles.json corners, three frames, optional tables."""
    _jpg(folder / "satellite" / "Mini.jpg", base["tile"])
    (folder / "tiles.json").write_text(
        json.dumps(
            {
                "format": TABLE_FORMAT,
                "regions": {
                    folder.name: {
                        "tiles": [
                            {
                                "key": "Mini",
                                "tl_lat": TL_LAT,
                                "tl_lon": TL_LON,
                                "br_lat": BR_LAT,
                                "br_lon": BR_LON,
                                "width": 200,
                                "height": 200,
                            }
                        ]
                    }
                },
            }
        )
    )
    for i, fid in enumerate(IDS):
        _jpg(folder / "drone" / f"DSC{fid:05d}.jpg", base["frames"][i], gps=(exifs or {}).get(fid))
    if pose_rows is not None:
        _xlsx(folder / f"{folder.name}.xlsx", header, pose_rows)
    if pxgt_rows is not None:
        _xlsx(folder / "pxGT_dem.xlsx", ["id", "pixel_x", "pixel_y"], pxgt_rows)
    return folder


def _check_records(region, aligner) -> list[dict]:
    recs = []
    for f in region.frames:
        assert all(v is None or isinstance(v, float) for v in (f.lon, f.lat, f.alt, f.yaw)), f
        rec = clean_call(process_frame, region, f, aligner, PROTOCOL)
        assert isinstance(rec, dict), rec  # a frame's problem is its record's status, never an exception
        assert rec["status"] in list(Status) and (rec["status"] == Status.LOCALIZED or rec["reason"]), rec
        gps = rec.get("gps")
        if gps is not None and not (all(math.isfinite(v) for v in gps) and abs(gps[1]) <= 90 and abs(gps[0]) <= 180):
            assert rec["status"] not in ("localized", "weak", "not_localized"), (
                rec
            )  # a bad GPS value never reaches the aligner
        json.dumps(jsonable(rec), allow_nan=False)  # the record is valid JSON as the run log writes it
        recs.append(rec)
    return recs


# ------------------------------------------------------------------------------------------------- xlsx
@FUZZ
@given(data=st.binary(max_size=1024))
def test_random_bytes_as_xlsx(tmp_path_factory, data):
    p = tmp_path_factory.mktemp("x") / "t.xlsx"
    p.write_bytes(data)
    out = clean_call(read_xlsx, p, POSE_COLUMNS)
    assert isinstance(out, (GeolocError, list))


@pytest.fixture(scope="module")
def xlsx_bytes(tmp_path_factory):
    p = _xlsx(
        tmp_path_factory.mktemp("xb") / "pose.xlsx",
        POSE_COLUMNS,
        [[7012, INSIDE[0], INSIDE[1], 500.0, 1.0, -2.0, 30.0]],
    )
    return p.read_bytes()


@FUZZ
@given(cut=st.floats(0.0, 1.0), flips=st.lists(st.tuples(st.floats(0.0, 1.0), st.integers(0, 255)), max_size=8))
def test_corrupted_xlsx(tmp_path_factory, xlsx_bytes, cut, flips):
    data = bytearray(xlsx_bytes[: max(1, int(len(xlsx_bytes) * cut))])
    for where, value in flips:
        data[min(len(data) - 1, int(where * len(data)))] = value
    p = tmp_path_factory.mktemp("xc") / "t.xlsx"
    p.write_bytes(bytes(data))
    out = clean_call(read_xlsx, p, POSE_COLUMNS)
    assert isinstance(out, (GeolocError, list))


@FUZZ
@given(
    rows=st.lists(
        st.tuples(
            ID_VALUE,
            st.one_of(st.just(INSIDE[0]), GPS_VALUE),
            st.one_of(st.just(INSIDE[1]), GPS_VALUE),
            *[GPS_VALUE] * 4,
        ),
        max_size=4,
    ),
    header=st.one_of(
        st.just(POSE_COLUMNS),
        st.permutations(POSE_COLUMNS).map(tuple),
        st.just(("ID", "LON", "LAT", "gps_alt", "Roll", "Pitch", "Yaw")),
        st.just(POSE_COLUMNS[:3]),
        st.just(("id", "lon", "lon", "lat")),
        st.just(()),
    ),
    pxgt=st.one_of(st.none(), st.lists(st.tuples(ID_VALUE, GPS_VALUE, GPS_VALUE), max_size=3)),
)
def test_fuzzed_pose_and_pxgt_tables(tmp_path_factory, base, sift, rows, header, pxgt):
    root = tmp_path_factory.mktemp("pose")
    folder = _region(
        root / "Mini", base, pose_rows=[list(r)[: len(header)] for r in rows], header=header, pxgt_rows=pxgt
    )
    before = snapshot(root)
    region = clean_call(read_region, folder)
    assert not isinstance(region, GeolocError), region  # table problems become warnings and per-frame reasons
    assert len(region.frames) == 3
    _check_records(region, sift)
    assert written(before, snapshot(root)) == []


# ------------------------------------------------------------------------------------------------- EXIF
DMS = st.tuples(*[st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))] * 3)


def _exif(lat_dms, lon_dms, lat_ref, lon_ref, alt):
    import piexif

    gps = {
        piexif.GPSIFD.GPSLatitude: lat_dms,
        piexif.GPSIFD.GPSLongitude: lon_dms,
        piexif.GPSIFD.GPSLatitudeRef: lat_ref,
        piexif.GPSIFD.GPSLongitudeRef: lon_ref,
    }
    if alt is not None:
        gps[piexif.GPSIFD.GPSAltitude] = alt
    return piexif.dump({"0th": {}, "Exif": {}, "GPS": gps, "1st": {}, "thumbnail": None})


EXIF = st.one_of(
    st.builds(
        _exif,
        DMS,
        DMS,
        st.sampled_from([b"N", b"S", b"X", b""]),
        st.sampled_from([b"E", b"W", b"?"]),
        st.one_of(st.none(), st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1))),
    ),
    st.binary(max_size=200).map(lambda b: b"Exif\x00\x00" + b),
    st.builds(
        exif.exif_bytes,
        st.one_of(st.just(INSIDE[0]), st.floats(-180, 180)),
        st.one_of(st.just(INSIDE[1]), st.floats(-90, 90)),
        st.one_of(st.none(), st.floats(-1e4, 1e4)),
    ),
)


@FUZZ
@given(exifs=st.lists(EXIF, min_size=3, max_size=3))
def test_fuzzed_exif_gps_without_tables(tmp_path_factory, base, sift, exifs):
    """No pose table: every frame's GPS comes from its (random) EXIF."""
    root = tmp_path_factory.mktemp("exif")
    folder = _region(root / "Mini", base, exifs=dict(zip(IDS, exifs)))
    for fid in IDS:
        gps = clean_call(exif.read_gps, folder / "drone" / f"DSC{fid:05d}.jpg")
        assert gps is None or (len(gps) == 3 and all(isinstance(v, float) for v in gps[:2]))
    region = clean_call(read_region, folder)
    assert not isinstance(region, GeolocError)
    _check_records(region, sift)


@FUZZ
@given(data=st.binary(max_size=512), prefix=st.sampled_from([b"", b"\xff\xd8\xff\xe1", b"\xff\xd8", b"\x89PNG"]))
def test_random_bytes_as_frame_image(tmp_path_factory, data, prefix):
    p = tmp_path_factory.mktemp("f") / "DSC00001.jpg"
    p.write_bytes(prefix + data)
    gps = clean_call(exif.read_gps, p)
    assert gps is None or (len(gps) == 3 and all(isinstance(v, float) for v in gps[:2]))
    img = clean_call(read_frame, p)
    assert isinstance(img, GeolocError) or (img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8)


# ---------------------------------------------------------------------------------------------- UAV-VisLoc
FLIGHT_COLUMNS = ("num", "filename", "date", "lat", "lon", "height", "Omega", "Kappa", "Phi1", "Phi2")
CSV_CELL = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from([str(INSIDE[0]), str(INSIDE[1]), "", "nan", "x", "1e999", "91"]),
    st.text(st.characters(blacklist_characters="\x00", blacklist_categories=("Cs",)), max_size=6),
)
FILENAME = st.one_of(
    st.sampled_from(
        ["01_0001.JPG", "01_0002.JPG", "missing.JPG", "", "../01_0001.JPG", "drone/../../x.JPG", "/etc/hostname"]
    ),
    st.text(st.characters(blacklist_characters="/\\\x00.", blacklist_categories=("Cs",)), max_size=8),
)


def _visloc(root: Path, base, rows, corners) -> Path:
    flight = root / "01"
    for i, name in enumerate(("01_0001.JPG", "01_0002.JPG")):
        _jpg(flight / "drone" / name, base["frames"][i])
    _jpg(flight / "satellite01.jpg", base["tile"])
    with open(root / "satellite_coordinates_range.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mapname", "LT_lat_map", "LT_lon_map", "RB_lat_map", "RB_lon_map"])
        w.writerow(["satellite01.tif", *corners])
    with open(flight / "01.csv", "w", newline="", encoding="utf-8", errors="surrogatepass") as fh:
        w = csv.writer(fh)
        w.writerow(FLIGHT_COLUMNS)
        w.writerows(rows)
    return flight


@FUZZ
@given(
    rows=st.lists(
        st.tuples(
            st.one_of(st.integers(0, 99).map(str), CSV_CELL),
            FILENAME,
            st.just("2023"),
            CSV_CELL,
            CSV_CELL,
            *[CSV_CELL] * 5,
        ),
        max_size=3,
    ),
    corners=st.one_of(st.just([TL_LAT, TL_LON, BR_LAT, BR_LON]), st.lists(CSV_CELL, min_size=4, max_size=4)),
)
def test_fuzzed_visloc_csvs(tmp_path_factory, base, sift, rows, corners):
    from geoloc.uav.region import load_region

    root = tmp_path_factory.mktemp("visloc")
    _visloc(root, base, rows, corners)
    before = snapshot(root)
    region = clean_call(load_region, root, "01")
    if not isinstance(region, GeolocError):
        assert len(region.frames) == len(rows)
        flight = (root / "01").resolve()
        for f, rec in zip(region.frames, _check_records(region, sift)):  # "..", absolute names: refused, not read
            assert f.path.resolve().is_relative_to(flight), (f.path, rec)
    assert written(before, snapshot(root)) == []


# Cases the properties above once found failing, kept as fixed regressions.
@pytest.mark.parametrize("num", ["nan", "inf", "1e999"])
def test_rejects_visloc_non_finite_num(tmp_path, base, num):
    from geoloc.uav.region import load_region

    _visloc(
        tmp_path,
        base,
        [[num, "01_0001.JPG", "2023", INSIDE[1], INSIDE[0], 1, 0, 0, 0, 0]],
        [TL_LAT, TL_LON, BR_LAT, BR_LON],
    )
    region = clean_call(load_region, tmp_path, "01")
    assert not isinstance(region, GeolocError) and region.frames[0].id is None


@pytest.mark.parametrize("name", ["../../outside.jpg", "drone/../../../outside.jpg", "<ABS>"])
def test_rejects_visloc_filename_escapes_the_flight(tmp_path, base, sift, name):
    from geoloc.uav.region import load_region

    outside = _jpg(tmp_path / "outside.jpg", base["frames"][0])
    root = tmp_path / "data"
    flight = _visloc(
        root,
        base,
        [["1", name.replace("<ABS>", str(outside)), "2023", INSIDE[1], INSIDE[0], 1, 0, 0, 0, 0]],
        [TL_LAT, TL_LON, BR_LAT, BR_LON],
    )
    region = clean_call(load_region, root, "01")
    assert not isinstance(region, GeolocError)
    (f,) = region.frames
    rec = process_frame(region, f, sift, PROTOCOL)
    assert f.path.resolve().is_relative_to(flight.resolve()) or rec["status"] == "error"
