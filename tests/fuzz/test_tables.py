"""Fuzzed CSV tables (``geoloc.tables.read_csv``, read by the astronaut manifest and UAV-VisLoc): random text,
quotes, separators, line breaks, NUL, BOM, duplicate or missing columns — rows of strings or a clear InputError."""

from pathlib import Path

import pytest
from fuzzing import FUZZ, clean_call
from hypothesis import given
from hypothesis import strategies as st

from geoloc.errors import GeolocError
from geoloc.tables import read_csv

COLUMNS = ("query_id", "image")
PIECES = st.sampled_from(
    [
        "query_id",
        "image",
        "rank",
        ",",
        ";",
        "\t",
        '"',
        '""',
        "\n",
        "\r\n",
        "\r",
        "\x00",
        "\ufeff",
        " ",
        "é",
        "../x",
        "/abs",
    ]
)
TEXT = st.one_of(st.text(max_size=200), st.lists(st.one_of(PIECES, st.text(max_size=5)), max_size=40).map("".join))


@FUZZ
@given(
    text=TEXT,
    header=st.sampled_from(
        [
            "",
            "query_id,image\n",
            "query_id,image,extra\n",
            "image\n",
            "\ufeffquery_id, image \n",
            "query_id,query_id,image\n",
        ]
    ),
    optional=st.one_of(st.none(), st.just(("extra",))),
)
def test_read_csv(tmp_path_factory, text, header, optional):
    p = tmp_path_factory.mktemp("csv") / "t.csv"
    p.write_text(header + text, encoding="utf-8", errors="surrogatepass")
    rows = clean_call(read_csv, p, COLUMNS, optional)
    if isinstance(rows, GeolocError):
        return
    for row in rows:  # every row has the required columns (a short row: empty strings), strings only
        assert set(COLUMNS) <= set(row), row
        assert all(isinstance(k, str) and isinstance(v, str) and v == v.strip() for k, v in row.items()), row


# Cases the properties above once found failing, kept as fixed regressions.
def _readers(tmp_path: Path, data: bytes):
    """The table as a manifest's queries.csv and as a UAV-VisLoc flight CSV."""
    from geoloc.astronaut.dataset import load_dataset
    from geoloc.uav.region import load_region

    (tmp_path / "m").mkdir()
    (tmp_path / "m" / "queries.csv").write_bytes(data)
    (tmp_path / "m" / "candidates.csv").write_text("query_id,rank,raster\n")
    flight = tmp_path / "v" / "01"
    flight.mkdir(parents=True)
    (tmp_path / "v" / "satellite_coordinates_range.csv").write_text(
        "mapname,LT_lat_map,LT_lon_map,RB_lat_map,RB_lon_map\n"
    )
    (flight / "01.csv").write_bytes(
        data.replace(b"query_id,image", b"num,filename,date,lat,lon,height,Omega,Kappa,Phi1,Phi2")
    )
    return {"manifest": lambda: load_dataset(tmp_path / "m"), "visloc": lambda: load_region(tmp_path / "v", "01")}


@pytest.mark.parametrize("reader", ["manifest", "visloc"])
def test_rejects_table_not_utf8(tmp_path, reader):
    read = _readers(tmp_path, "query_id,image\nq1,café.jpg\n".encode("latin-1"))[reader]
    assert isinstance(clean_call(read), GeolocError)


@pytest.mark.parametrize("reader", ["manifest", "visloc"])
def test_rejects_table_field_over_csv_limit(tmp_path, reader):
    read = _readers(tmp_path, b"query_id,image\nq1," + b"x" * 200_000 + b"\n")[reader]
    assert isinstance(clean_call(read), GeolocError)
