import math
import os

import numpy as np
import pytest

from geoloc.atomicio import atomic_write_text, jsonable, remove_stale_tmp


def test_atomic_write_replaces_existing_and_leaves_no_temporary(tmp_path):
    p = tmp_path / "x.txt"
    p.write_text("old")
    atomic_write_text(p, "new")
    assert p.read_text() == "new"
    assert sorted(os.listdir(tmp_path)) == ["x.txt"]


def test_atomic_write_error_names_the_target(tmp_path):
    (tmp_path / "f").write_text("a file, not a folder")
    with pytest.raises(OSError) as exc:
        atomic_write_text(tmp_path / "f" / "x.txt", "data")
    assert exc.value.filename == str(tmp_path / "f" / "x.txt")


def test_remove_stale_tmp_removes_only_hidden_temporaries(tmp_path):
    keep = [tmp_path / "summary.json", tmp_path / "notes.tmp", tmp_path / ".hidden"]
    stale = [tmp_path / ".summary.json.abc123.tmp", tmp_path / ".uav.geojson.x.tmp"]
    for p in keep + stale:
        p.write_text("x")
    assert remove_stale_tmp(tmp_path) == sorted(stale)
    assert sorted(tmp_path.iterdir()) == sorted(keep)
    assert remove_stale_tmp(tmp_path / "missing") == []


def test_jsonable_converts_numpy_and_non_finite():
    out = jsonable({"a": np.float32(1.5), "b": np.array([1, 2]), "c": [math.nan, (np.int64(3), math.inf)]})
    assert out == {"a": 1.5, "b": [1, 2], "c": [None, [3, None]]}
    assert type(out["a"]) is float and type(out["c"][1][0]) is int
