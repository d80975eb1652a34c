"""A CLI run into a folder that holds an earlier run: refused without --resume or --overwrite, an invalid log line
named by file and line before anything is rewritten, another pipeline's folder refused."""

from __future__ import annotations

import json

import pytest

from geoloc.localization.record import SCHEMA_VERSION


def _uav(run_cli, flight, out, *extra):
    args = ["uav", "--aligner", "sift", "--data", flight, "--out", out, "--crop-size", "320", "--device", "cpu"]
    return run_cli([*args, "--limit", "2", "--no-report", *extra])


def _keys(out):
    return [json.loads(line)["key"] for line in (out / "frames.jsonl").read_text().splitlines()]


@pytest.fixture
def first_run(run_cli, uav_flight, tmp_path):
    out = tmp_path / "out"
    res = _uav(run_cli, uav_flight, out)
    assert res.exit_code == 0, res.stderr
    return out


def test_a_rerun_without_resume_or_overwrite_is_refused_and_keeps_the_results(run_cli, uav_flight, first_run):
    before = _keys(first_run)
    res = _uav(run_cli, uav_flight, first_run, "--limit", "1")
    assert res.exit_code == 1
    err = res.stderr.strip().splitlines()
    assert err[0] == f"error: {first_run}: this folder holds 2 finished result(s) of an earlier run (2 in frames.jsonl)"
    assert "--resume" in err[1] and "--overwrite" in err[1] and len(err) == 2
    assert _keys(first_run) == before
    assert _uav(run_cli, uav_flight, first_run, "--resume", "--overwrite").exit_code == 2
    res = _uav(run_cli, uav_flight, first_run, "--limit", "1", "--overwrite")
    assert res.exit_code == 0, res.stderr
    assert "--overwrite: 2 finished record(s) of the earlier run" in res.stderr
    assert _keys(first_run) == before[:1]


def test_an_invalid_log_line_is_named_and_nothing_is_rewritten_until_skipped(run_cli, uav_flight, first_run):
    log = first_run / "frames.jsonl"
    log.write_text(log.read_text() + '{"key": "KillFlight/x"}\n')
    before = {p.name: p.read_bytes() for p in first_run.iterdir() if p.is_file()}
    res = _uav(run_cli, uav_flight, first_run, "--resume")
    assert res.exit_code == 1
    assert f"error: {log}: line 3 is not a valid record (" in res.stderr
    assert {p.name: p.read_bytes() for p in first_run.iterdir() if p.is_file()} == before
    res = _uav(run_cli, uav_flight, first_run, "--resume", "--skip-bad-records")
    assert res.exit_code == 0, res.stderr
    assert "1 invalid record(s) skipped (frames.jsonl line 3)" in res.stderr
    assert len(_keys(first_run)) == 2


def test_a_folder_of_another_pipeline_is_refused(run_cli, uav_flight, first_run):
    run = first_run / "run.json"
    run.write_text(json.dumps({**json.loads(run.read_text()), "pipeline": "queries"}))
    for extra in ([], ["--resume"], ["--overwrite"]):
        res = _uav(run_cli, uav_flight, first_run, *extra)
        assert res.exit_code == 1 and "another pipeline's run (queries, not uav)" in res.stderr
    assert json.loads(run.read_text())["pipeline"] == "queries"


def test_resume_of_a_folder_of_schema_version_2_is_refused_in_one_line(run_cli, uav_flight, first_run):
    """Version 2 gave astronaut candidates statuses of their own: a folder of it is not resumed as this version's."""
    run = first_run / "run.json"
    run.write_text(json.dumps({**json.loads(run.read_text()), "schema_version": 2}))
    before = {p.name: p.read_bytes() for p in first_run.iterdir() if p.is_file()}
    res = _uav(run_cli, uav_flight, first_run, "--resume")
    assert res.exit_code == 1
    err = [line for line in res.stderr.splitlines() if line.startswith(("error:", "hint:"))]
    assert err[0] == (
        f"error: {first_run}: cannot resume: the records in this folder are of schema version 2, this version "
        f"writes {SCHEMA_VERSION}"
    )
    assert SCHEMA_VERSION == 3 and len(err) == 2 and err[1].startswith("hint:")
    assert {p.name: p.read_bytes() for p in first_run.iterdir() if p.is_file()} == before


def test_an_empty_out_is_a_usage_error(run_cli, uav_flight):
    assert _uav(run_cli, uav_flight, "").exit_code == 2


def test_a_wrong_protocol_is_refused_before_the_demo_data_is_written(run_cli, tmp_path):
    res = run_cli(["astronaut", "--protocol", "uavloc-m3", "--out", tmp_path / "out"])
    assert res.exit_code == 1, res.stderr
    assert not (tmp_path / "out" / "demo-data").exists()
