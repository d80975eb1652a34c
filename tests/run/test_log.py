import errno
import json
import os

import pytest

from geoloc.errors import InputError
from geoloc.run.log import RunLog, iter_records, read_line, read_range


def test_append_is_durable_and_resume_cuts_a_torn_line(tmp_path):
    path = tmp_path / "log.jsonl"
    with RunLog(path, key="id") as log:
        log.append({"id": "a", "value": float("nan")})
        log.append({"id": "b", "value": 2})
    # A crash mid-write leaves a torn last line.
    with open(path, "a") as fh:
        fh.write('{"id": "c", "val')
    with RunLog(path, key="id", resume=True) as log:
        assert [r["id"] for _, r in log.scan()] == ["a", "b"]
        log.append({"id": "c", "value": 3})
    lines = path.read_text().splitlines()
    assert [json.loads(line)["id"] for line in lines] == ["a", "b", "c"]
    assert json.loads(lines[0])["value"] is None  # NaN is not JSON


def test_a_log_that_is_one_torn_line_resumes_empty(tmp_path):
    path = tmp_path / "log.jsonl"
    path.write_text('{"id": "a", "x": ' + "1" * 100_000)  # longer than one backwards read block
    with RunLog(path, key="id", resume=True) as log:
        assert list(log.scan()) == []
    assert path.read_bytes() == b""


def test_without_resume_the_log_starts_empty(tmp_path):
    path = tmp_path / "log.jsonl"
    with RunLog(path, key="id") as log:
        log.append({"id": "a"})
    with RunLog(path, key="id") as log:
        assert list(log.scan()) == []


def test_offsets_address_records_and_ranges(tmp_path):
    path = tmp_path / "log.jsonl"
    with RunLog(path, key="id") as log:
        a = log.append({"id": "a", "n": 1})
        span = log.append_many([{"id": "b", "n": 2}, {"id": "b", "n": 3}])
        c = log.append({"id": "c", "n": 4})
        offsets = [off for off, _ in log.scan()]
        assert offsets[0] == a and offsets[1] == span[0] and offsets[-1] == c == span[1]
    with open(path, "rb") as fh:
        assert read_line(fh, c) == {"id": "c", "n": 4}
        assert read_line(fh, a) == {"id": "a", "n": 1}
        assert [r["n"] for r in read_range(fh, *span)] == [2, 3]


def test_keep_only_drops_other_keys_and_returns_contiguous_ranges(tmp_path):
    path = tmp_path / "log.jsonl"
    with RunLog(path, key="id") as log:
        log.append_many([{"id": "a", "n": 1}, {"id": "a", "n": 2}])
        log.append({"id": "x", "n": 9})
        log.append({"id": "b", "n": 3})
    with RunLog(path, key="id", resume=True) as log:
        spans = log.keep_only({"a", "b"})
        assert set(spans) == {"a", "b"}
        log.append({"id": "c", "n": 4})
    with open(path, "rb") as fh:
        assert [r["n"] for r in read_range(fh, *spans["a"])] == [1, 2]
        assert [r["n"] for r in read_range(fh, *spans["b"])] == [3]
    assert [json.loads(line)["id"] for line in path.read_text().splitlines()] == ["a", "a", "b", "c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.jsonl"]


class _FullDisk:
    """A log file on a disk that fills up after ``room`` more bytes: writes what fits, then ENOSPC."""

    def __init__(self, fh, room: int):
        self._fh, self.room = fh, room

    def write(self, data) -> int:
        if self.room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = self._fh.write(bytes(data[: self.room]))
        self.room -= n
        return n

    def __getattr__(self, name):
        return getattr(self._fh, name)


def test_a_write_on_a_full_disk_names_the_log_and_leaves_it_whole_up_to_the_last_record(tmp_path):
    path = tmp_path / "log.jsonl"
    with RunLog(path, key="id") as log:
        log.append({"id": "a", "n": 1})
        log._fh = _FullDisk(log._fh, room=10)  # the next record does not fit
        with pytest.raises(OSError) as info:
            log.append({"id": "b", "n": 2, "pad": "x" * 100})
        assert info.value.errno == errno.ENOSPC and info.value.filename == str(path)
    assert path.read_text() == '{"id": "a", "n": 1}\n'  # the partial line was cut back
    with RunLog(path, key="id", resume=True) as log:
        assert [r["id"] for _, r in log.scan()] == ["a"]
        log.append({"id": "b", "n": 2})
    assert [json.loads(line)["id"] for line in path.read_text().splitlines()] == ["a", "b"]


RECORD = {"key": "a", "status": "localized", "reason_code": None, "reason": "", "aligner": "sift", "centre": [8, 47]}


def _log(path, *records):
    path.write_text("".join(json.dumps(r) + "\n" for r in records))
    return path


@pytest.mark.parametrize(
    "bad, why",
    [
        ({"key": "b"}, "'status' is a required property"),
        ({**RECORD, "key": "b", "centre": [999, 999]}, "centre/.: 999 is greater than the maximum"),
    ],
)
def test_a_record_that_breaks_its_schema_is_refused_by_line_before_the_log_changes(tmp_path, bad, why):
    path = _log(tmp_path / "log.jsonl", RECORD, bad, {**RECORD, "key": "c"})
    before = path.read_bytes()
    with RunLog(path, key="key", resume=True, schema="record-common") as log:
        with pytest.raises(InputError, match=rf"line 2 is not a valid record \(.*{why}") as info:
            log.read_back()
        assert info.value.path == str(path)
    assert path.read_bytes() == before
    with RunLog(path, key="key", resume=True, schema="record-common") as log:
        done, duplicates = log.read_back(skip_bad=True)
        assert sorted(done) == ["a", "c"] and log.skipped == [2] and duplicates == []
    assert [json.loads(line)["key"] for line in path.read_text().splitlines()] == ["a", "c"]


def test_a_log_is_read_against_the_schema_its_name_gives(tmp_path):
    path = _log(tmp_path / "frames.jsonl", {"key": "r/x"})
    with pytest.raises(InputError, match="line 1 is not a valid record") as info:
        list(iter_records(path))
    assert info.value.path == str(path)
    assert list(iter_records(_log(tmp_path / "log.jsonl", {"key": "r/x"}))) == [{"key": "r/x"}]  # no schema
