"""Checks shared by the tests that interrupt real runs: logs read strictly, a UAV run's outputs against the
uninterrupted run's."""

from __future__ import annotations

import json
from pathlib import Path

TIMING = {"seconds", "timing", "aligner_s"}


def strip(r: dict) -> dict:
    """A record without its timings (which differ from run to run)."""
    return {k: v for k, v in r.items() if k not in TIMING}


def lines(path: Path) -> list[dict]:
    """A log's records; fails on a torn last line or a line that does not parse."""
    text = path.read_text(encoding="utf-8")
    assert text == "" or text.endswith("\n"), "torn last line"
    return [json.loads(line) for line in text.splitlines()]  # every line must parse


def assert_same_uav_run(out: Path, ref: Path, n: int) -> None:
    """``out`` holds exactly the uninterrupted run ``ref``'s n records (each once), GeoJSON and summary."""
    from geoloc.uav.pipeline import GEOJSON_NAME, LOG_NAME, SUMMARY_NAME

    records = lines(out / LOG_NAME)
    keys = [r["key"] for r in records]
    assert len(keys) == len(set(keys)) == n  # no duplicate, none lost
    assert {r["key"]: strip(r) for r in records} == {r["key"]: strip(r) for r in lines(ref / LOG_NAME)}
    assert json.loads((out / GEOJSON_NAME).read_text()) == json.loads((ref / GEOJSON_NAME).read_text())
    s, s_ref = (json.loads((d / SUMMARY_NAME).read_text())["regions"] for d in (out, ref))
    for summary in (s, s_ref):
        for region in summary.values():
            region.pop("fps")
    assert s == s_ref
