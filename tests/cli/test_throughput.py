"""A command's own throughput: the items it ran over its wall time, apart from the records' per-item seconds."""

from __future__ import annotations

import json

import pytest

from geoloc.cli.common import Throughput
from geoloc.run.loop import DUPLICATE_SKIPPED, FINISHED_EARLIER
from geoloc.run.parallel import SerialExecutor, ThreadExecutor


def test_only_the_items_this_run_ran_are_counted_and_the_progress_still_sees_every_one():
    seen = []
    clock = Throughput(ThreadExecutor(3))
    progress = clock.counting(lambda key, status: seen.append((key, status)))
    for key, status in [("a", FINISHED_EARLIER), ("b", "localized"), ("c", DUPLICATE_SKIPPED), ("d", "weak")]:
        progress(key, status)
    clock.stop()
    assert clock.items == 2 and len(seen) == 4 and clock.seconds > 0
    assert clock.to_dict()["items_per_s"] == round(2 / clock.seconds, 4) and clock.to_dict()["at_a_time"] == 3
    assert clock.line("frames").startswith("this run: 2 frames in ") and clock.line("frames").endswith(", 3 at a time")


def test_a_run_that_ran_nothing_has_no_rate():
    clock = Throughput(SerialExecutor()).stop()
    assert clock.per_second is None and clock.to_dict()["items_per_s"] is None
    assert clock.line("frames") == f"this run: 0 frames in {clock.seconds:.1f} s"


def test_the_uav_command_reports_the_frames_it_ran_and_a_resume_runs_none(run_cli, uav_flight, tmp_path):
    out = tmp_path / "out"
    args = ["uav", "--aligner", "sift", "--data", uav_flight, "--out", out, "--crop-size", "320", "--device", "cpu"]
    args += ["--limit", "3", "--threads", "2", "--no-report", "--format", "json"]
    first = run_cli(args)
    assert first.exit_code == 0, first.stderr
    run = json.loads(first.stdout)["run"]
    assert run["items"] == 3 and run["at_a_time"] == 2
    assert run["items_per_s"] == pytest.approx(3 / run["seconds"], rel=1e-2)
    again = run_cli([*args, "--resume"])
    assert again.exit_code == 0, again.stderr
    assert json.loads(again.stdout)["run"]["items"] == 0
