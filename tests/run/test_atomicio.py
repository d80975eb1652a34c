import math
import os

import numpy as np
import pytest

from geoloc.run.atomicio import atomic_folder, atomic_path, atomic_write_text, jsonable, remove_stale_tmp
from geoloc.run.safepath import safe_stem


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


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield 0o027
    os.umask(old)


def test_atomic_files_and_folders_get_the_umask_modes_of_plain_ones(tmp_path, umask_027):
    plain = tmp_path / "plain.txt"
    plain.write_text("x")
    (tmp_path / "plain_dir").mkdir()
    atomic_write_text(tmp_path / "a.txt", "x")
    with atomic_path(tmp_path / "b.npy", ".npy") as tmp:
        np.save(tmp, np.zeros(3))
    with atomic_folder(tmp_path / "d") as staging:
        (staging / "inside.txt").write_text("x")
    mode = lambda p: p.stat().st_mode & 0o777  # noqa: E731
    assert mode(plain) == 0o640 and mode(tmp_path / "plain_dir") == 0o750
    assert mode(tmp_path / "a.txt") == mode(tmp_path / "b.npy") == mode(plain)
    assert mode(tmp_path / "d") == mode(tmp_path / "plain_dir")
    assert np.load(tmp_path / "b.npy").tolist() == [0, 0, 0]
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "b.npy", "d", "plain.txt", "plain_dir"]


def test_atomic_path_keeps_the_old_file_when_the_writer_fails(tmp_path):
    target = tmp_path / "x.bin"
    target.write_bytes(b"old")
    with pytest.raises(ValueError), atomic_path(target) as tmp:
        tmp.write_bytes(b"half")
        raise ValueError("writer failed")
    assert target.read_bytes() == b"old" and sorted(os.listdir(tmp_path)) == ["x.bin"]


def test_atomic_folder_replaces_whole_or_keeps_the_first(tmp_path):
    target = tmp_path / "out"
    target.mkdir()
    (target / "stale.txt").write_text("old run")
    with atomic_folder(target) as staging:
        (staging / "new.txt").write_text("new run")
    assert sorted(os.listdir(target)) == ["new.txt"]
    with atomic_folder(target, replace=False) as staging:  # another writer finished first: its folder stays
        (staging / "late.txt").write_text("late")
    assert sorted(os.listdir(target)) == ["new.txt"] and sorted(os.listdir(tmp_path)) == ["out"]
    with pytest.raises(RuntimeError), atomic_folder(target) as staging:
        (staging / "half.txt").write_text("x")
        raise RuntimeError("build failed")
    assert sorted(os.listdir(target)) == ["new.txt"] and sorted(os.listdir(tmp_path)) == ["out"]


def test_remove_stale_tmp_also_removes_staging_folders(tmp_path):
    (tmp_path / ".stac.abc.tmp" / "items").mkdir(parents=True)
    (tmp_path / "keep.tmp").mkdir()
    assert remove_stale_tmp(tmp_path) == [tmp_path / ".stac.abc.tmp"]
    assert sorted(os.listdir(tmp_path)) == ["keep.tmp"]


def test_safe_stem_keeps_plain_keys_and_hashes_the_others():
    assert safe_stem("q_0042") == "q_0042"
    a, b = safe_stem("Region/01/frame 7.jpg"), safe_stem("Region_01_frame_7.jpg")
    assert a.startswith("Region_01_frame_7.jpg-") and a != b and "/" not in a
    assert safe_stem("../x").startswith("x-") and safe_stem("..", "query").startswith("query-")
