"""The run loop on a tiny job with known answers: order, resume, refusal, failures, limit, related rows."""

from __future__ import annotations

import dataclasses
import json

import pytest

from geoloc.errors import ExportFailedError, InputError
from geoloc.export.item import export_failed
from geoloc.run.loop import RUN_FILE, Job, Output, RunOptions, finished_records, run_job
from geoloc.run.parallel import SerialExecutor

LOGS = ("items.jsonl", "parts.jsonl")


def _task(aligner, item: int, calls: list) -> Output:
    calls.append(item)
    if item == 3:
        raise RuntimeError("boom")
    return Output(
        {"key": f"k{item}", "value": item * item, "status": "ok"},
        ([{"key": f"k{item}", "part": j} for j in range(item % 3)],),
    )


def _job(items, calls, seen=None):
    def finish(records):
        rows = list(records)
        if seen is not None:
            seen.append([o.record["key"] for o in rows])
        return {
            "n": len(rows),
            "keys": [o.record["key"] for o in rows],
            "parts": [(p["key"], p["part"]) for o in rows for p in o.related[0]],
        }

    return Job(
        items=items,
        key=lambda i: f"k{i}",
        task=_task,
        failed=lambda i, err: Output({"key": f"k{i}", "status": "error", "reason": err}, ([],)),
        finish=finish,
        shared=(calls,),
    )


def _run(tmp_path, items, calls, settings=None, compare=None, warn=None, pipeline=None, **options):
    """``run_job`` over ``items``; ``options``: the :class:`RunOptions` fields."""
    return run_job(
        _job(items, calls),
        out_dir=tmp_path,
        logs=LOGS,
        key_field="key",
        settings=settings or {"aligner": "none", "threshold": 1},
        compare=compare,
        options=RunOptions(**options),
        warn=warn,
        pipeline=pipeline,
    )


class Reversed(SerialExecutor):
    """Finishes items in reverse order (as a cluster may)."""

    def map(self, fn, items, aligner, *shared):
        done = list(super().map(fn, items, aligner, *shared))
        return iter(done[::-1])


def test_outputs_are_in_item_order_whatever_the_completion_order(tmp_path):
    calls = []
    serial, _ = _run(tmp_path / "a", range(6), calls)
    reversed_, records = _run(tmp_path / "b", range(6), calls, executor=Reversed())
    assert serial == reversed_
    assert serial["keys"] == [f"k{i}" for i in range(6)]
    assert serial["parts"] == [(f"k{i}", j) for i in range(6) if i != 3 for j in range(i % 3)]
    logged = [json.loads(line)["key"] for line in (tmp_path / "b" / LOGS[0]).read_text().splitlines()]
    assert logged == [f"k{i}" for i in reversed(range(6))]  # the log is in completion order
    assert [o.record["key"] for o in records] == serial["keys"]


def test_a_crashed_task_gets_a_failed_record_and_the_run_goes_on(tmp_path):
    summary, records = _run(tmp_path, range(5), [])
    by_key = {o.record["key"]: o.record for o in records}
    assert by_key["k3"]["status"] == "error" and "RuntimeError: boom" in by_key["k3"]["reason"]
    assert by_key["k4"]["value"] == 16 and summary["n"] == 5


def test_resume_runs_only_what_is_missing_and_gives_the_uninterrupted_result(tmp_path):
    full, _ = _run(tmp_path / "full", range(7), [])
    calls = []
    _run(tmp_path / "cut", range(7), calls, limit=3)
    assert calls == [0, 1, 2]
    # a kill left a torn line, related rows of an unfinished item and a half-written temporary
    with open(tmp_path / "cut" / LOGS[0], "a") as fh:
        fh.write('{"key": "k3", "val')
    with open(tmp_path / "cut" / LOGS[1], "a") as fh:
        fh.write(json.dumps({"key": "k5", "part": 0}) + "\n")
    (tmp_path / "cut" / ".summary.json.x1y2.tmp").write_text("{")
    calls.clear()
    resumed, _ = _run(tmp_path / "cut", range(7), calls, resume=True)
    assert calls == [3, 4, 5, 6]
    assert resumed == full
    assert not list((tmp_path / "cut").glob(".*.tmp"))


def test_resume_with_other_settings_is_refused(tmp_path):
    _run(tmp_path, range(2), [], settings={"aligner": "sift", "threshold": 1, "note": "a"})
    with pytest.raises(InputError) as info:
        _run(
            tmp_path,
            range(2),
            [],
            resume=True,
            settings={"aligner": "orb", "threshold": 1, "note": "b"},
            compare=("aligner", "threshold"),
        )
    assert "aligner" in info.value.message and "note" not in info.value.message
    calls = []
    _run(
        tmp_path,
        range(3),
        calls,
        resume=True,
        settings={"aligner": "sift", "threshold": 1, "note": "b"},
        compare=("aligner", "threshold"),
    )
    assert calls == [2]
    assert json.loads((tmp_path / RUN_FILE).read_text())["note"] == "b"


def test_limit_keeps_the_first_items_of_the_input_finished_ones_included(tmp_path):
    calls = []
    _run(tmp_path, range(4), calls)
    calls.clear()
    summary, _ = _run(tmp_path, range(10), calls, resume=True, limit=6)
    assert calls == [4, 5]
    assert summary["keys"] == [f"k{i}" for i in range(6)]
    summary, _ = _run(tmp_path, range(10), calls, resume=True, limit=2)  # earlier records stay, after the input's
    assert summary["keys"] == [f"k{i}" for i in range(6)]
    with pytest.raises(InputError):
        _run(tmp_path / "neg", range(3), [], limit=-1)
    assert not (tmp_path / "neg").exists()  # refused before the folder is made


# ---------------------------------------------------------------------- the run's options
def test_run_options_default_to_a_fresh_serial_run_of_every_item():
    options = RunOptions()
    assert (options.resume, options.limit, options.skip_bad, options.device) == (False, None, False, "auto")
    assert options.plot_dir is None and options.progress is None and options.executor is None
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.limit = 3


def test_run_options_check_the_limit_and_make_the_plot_folder_a_path(tmp_path):
    with pytest.raises(InputError, match="limit must be ≥ 0, got -1"):
        RunOptions(limit=-1)
    assert RunOptions(limit=0).limit == 0
    assert RunOptions(plot_dir=str(tmp_path / "plots")).plot_dir == tmp_path / "plots"


def test_the_run_options_reach_the_loop(tmp_path):
    seen, calls = [], []
    summary, _ = run_job(
        _job(range(5), calls),
        out_dir=tmp_path,
        logs=LOGS,
        key_field="key",
        settings={"aligner": "none"},
        options=RunOptions(limit=2, progress=lambda key, status: seen.append((key, status)), executor=Reversed()),
    )
    assert calls == [0, 1] and summary["keys"] == ["k0", "k1"]
    assert seen == [("k1", "ok"), ("k0", "ok")]  # as the executor finished them
    calls.clear()
    seen.clear()
    options = RunOptions(resume=True, progress=lambda key, status: seen.append((key, status)))
    run_job(
        _job(range(3), calls),
        out_dir=tmp_path,
        logs=LOGS,
        key_field="key",
        settings={"aligner": "none"},
        options=options,
    )
    assert calls == [2] and seen == [("k0", "finished earlier"), ("k1", "finished earlier"), ("k2", "ok")]


def test_items_are_consumed_lazily(tmp_path):
    pulled = []

    def items():
        for i in range(4):
            pulled.append(i)
            yield i

    calls = []

    class Watching(SerialExecutor):
        def map(self, fn, items_, aligner, *shared):
            for done in super().map(fn, items_, aligner, *shared):
                assert len(pulled) == done.index + 1  # no item read ahead of the one that runs
                yield done

    _run(tmp_path, items(), calls, executor=Watching())
    assert calls == [0, 1, 2, 3]


# ---------------------------------------------------------------------- unique keys, strict resume, temporaries
def test_duplicate_keys_give_one_record_one_warning_and_resume_never_adds_one(tmp_path):
    items = [0, 1, 1, 2, 1]
    for resume in (False, True, True):
        calls, warnings = [], []
        summary, _ = _run(tmp_path, items, calls, resume=resume, warn=warnings.append)
        assert summary["keys"] == ["k0", "k1", "k2"]
        assert calls == ([] if resume else [0, 1, 2])
        assert warnings == ["2 duplicate key(s) in the input, those items skipped (the first is kept): k1"]
        logged = [json.loads(line)["key"] for line in (tmp_path / LOGS[0]).read_text().splitlines()]
        assert logged == ["k0", "k1", "k2"]


@pytest.mark.parametrize("bad", ["42", "[1, 2]", '"text"', "garbage{", '{"no_key": 1}'])
def test_resume_treats_a_line_that_is_not_a_record_as_torn_and_says_so(tmp_path, bad):
    full, _ = _run(tmp_path / "full", range(5), [])
    log = tmp_path / "cut" / LOGS[0]
    _run(tmp_path / "cut", range(5), [])
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines[:2] + [bad + "\n"] + lines[3:]))  # record k2 replaced by a bad line mid-log
    calls, warnings = [], []
    resumed, _ = _run(tmp_path / "cut", range(5), calls, resume=True, warn=warnings.append)
    assert resumed == full and calls == [2]
    assert warnings == [
        "resume: 1 unreadable log line(s) skipped (1 in items.jsonl): treated as torn, items without a record run again"
    ]
    assert all(isinstance(json.loads(line), dict) for line in log.read_text().splitlines())


def test_resume_removes_every_writers_temporaries_anywhere_in_the_folder(tmp_path):
    from geoloc.run.atomicio import temporary_beside

    _run(tmp_path, range(2), [])
    gpkg = temporary_beside(tmp_path / "uav.gpkg", ".gpkg")  # what GDAL writes into, named by the GeoPackage writer
    journal = gpkg.with_name(gpkg.name + "-journal")  # and SQLite beside it
    journal.write_bytes(b"j")
    export = temporary_beside(tmp_path / "exports" / "k0.tif")
    keep = [tmp_path / "notes.tmp.txt", tmp_path / "exports" / "k0.tif", tmp_path / ".hidden"]
    for p in keep:
        p.write_bytes(b"x")
    _run(tmp_path, range(2), [], resume=True)
    assert not gpkg.exists() and not journal.exists() and not export.exists()
    assert all(p.exists() for p in keep)


def test_resume_refuses_records_of_another_schema_version(tmp_path):
    from geoloc.run.loop import check_settings

    (tmp_path / "run.json").write_text(json.dumps({"aligner": "sift"}))  # written before schema versions
    with pytest.raises(InputError, match="schema version 1, this version writes 2") as exc:
        check_settings(tmp_path, {"schema_version": 2, "aligner": "sift"}, resume=True, compare=("aligner",))
    assert "\n" not in exc.value.message
    check_settings(tmp_path, {"schema_version": 2, "aligner": "sift"}, resume=False)  # a new run may start
    check_settings(tmp_path, {"schema_version": 2, "aligner": "sift"}, resume=True, compare=("aligner",))


def _export_task(aligner, item: int, failing: set) -> Output:
    export = (
        {"error": "RasterioIOError: Write failed", "failed": True} if item in failing else {"geotiff": f"{item}.tif"}
    )
    return Output({"key": f"k{item}", "status": "ok", "export": export}, ([],))


def _export_run(tmp_path, failing: set, resume=False, warn=None):
    job = dataclasses.replace(_job(range(4), []), task=_export_task, shared=(failing,), unfinished=export_failed)
    options = RunOptions(resume=resume)
    return run_job(
        job, out_dir=tmp_path, logs=LOGS, key_field="key", settings={"aligner": "none"}, options=options, warn=warn
    )


def test_an_item_whose_export_failed_ends_the_run_with_an_error_and_resume_redoes_it(tmp_path):
    with pytest.raises(
        ExportFailedError, match=r"1 item\(s\) could not be finished \(first: k2: exports not written: Ras"
    ):
        _export_run(tmp_path, {2})
    assert json.loads((tmp_path / LOGS[0]).read_text().splitlines()[2])["export"]["failed"] is True
    warnings = []
    summary, records = _export_run(tmp_path, set(), resume=True, warn=warnings.append)
    assert summary["keys"] == ["k0", "k1", "k2", "k3"]
    assert [o.record["export"] for o in records][2] == {"geotiff": "2.tif"}
    assert [json.loads(line)["key"] for line in (tmp_path / LOGS[0]).read_text().splitlines()] == [
        "k0",
        "k1",
        "k3",
        "k2",
    ]  # the failed record is gone, the redone one appended
    assert warnings == ["resume: 1 unfinished item(s) (exports not written) run again"]


def test_resume_keeps_the_last_of_duplicated_records_and_says_so(tmp_path):
    _run(tmp_path, range(3), [])
    log = tmp_path / LOGS[0]
    lines = log.read_text().splitlines(keepends=True)
    log.write_text("".join(lines) + lines[1].replace('"value": 1', '"value": 7'))
    warnings = []
    _, records = _run(tmp_path, range(3), [], resume=True, warn=warnings.append)
    assert [o.record["value"] for o in records] == [0, 7, 4]
    assert warnings == ["resume: 1 duplicate record(s) in items.jsonl (k1): the last of each key is kept"]
    assert len(log.read_text().splitlines()) == 3


def test_a_folder_written_by_another_pipeline_is_refused_before_anything_changes(tmp_path):
    _run(tmp_path, range(2), [], pipeline="astronaut")
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    for resume in (False, True):
        with pytest.raises(InputError, match=r"this folder holds another pipeline's run \(astronaut, not uav\)"):
            _run(tmp_path, range(2), [], pipeline="uav", resume=resume)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    assert json.loads((tmp_path / RUN_FILE).read_text())["pipeline"] == "astronaut"
    _run(tmp_path, range(2), [], pipeline="astronaut", resume=True)  # its own pipeline resumes


@pytest.mark.parametrize("name", [LOGS[0], ".geoloc.lock"])
def test_a_symbolic_link_inside_the_run_folder_is_refused_not_written_through(tmp_path, name):
    outside = tmp_path / "outside.txt"
    outside.write_text("keep me\n")
    out = tmp_path / "out"
    _run(out, range(2), [])
    (out / name).unlink(missing_ok=True)
    (out / name).symlink_to(outside)
    for resume in (False, True):
        with pytest.raises(InputError, match="is a symbolic link"):
            _run(out, range(2), [], resume=resume)
    assert outside.read_text() == "keep me\n"


def test_every_run_removes_a_killed_runs_temporaries_first(tmp_path):
    from geoloc.run.atomicio import temporary_beside

    stale = [temporary_beside(tmp_path / "uav.gpkg", ".gpkg"), temporary_beside(tmp_path / "x" / "features")]
    _run(tmp_path, range(2), [])  # not a resume
    assert not any(p.exists() for p in stale)


def test_finished_records_counts_the_run_logs_of_a_folder(tmp_path):
    assert finished_records(tmp_path / "none") == {}
    (tmp_path / "calibration").mkdir()
    (tmp_path / "frames.jsonl").write_text('{"key": "a"}\n\n{"key": "b"}\n')
    (tmp_path / "calibration" / "queries.jsonl").write_text('{"query_id": "q"}\n')
    (tmp_path / "other.jsonl").write_text('{"x": 1}\n')
    assert finished_records(tmp_path) == {"calibration/queries.jsonl": 1, "frames.jsonl": 2}
