"""The pipeline registry: each pipeline's spec names the files its runs write, and their schemas fit the records."""

from __future__ import annotations

import json

import pytest

import geoloc.report.collect  # noqa: F401  (the report imports, so registers, every pipeline's spec)
from geoloc.errors import UnknownNameError
from geoloc.run.log import iter_records
from geoloc.run.loop import RUN_FILE
from geoloc.run.pipelines import find_pipeline, pipeline_spec, registered
from geoloc.run.schemas import log_schema, problem


def test_the_registry_knows_both_pipelines():
    assert [s.name for s in registered()] == ["astronaut", "uav"]
    assert all(pipeline_spec(s.name) is s for s in registered())
    with pytest.raises(UnknownNameError, match="unknown pipeline 'bench'") as info:
        pipeline_spec("bench")
    assert info.value.hint == "known pipelines: astronaut, uav"


@pytest.fixture(params=["astronaut", "uav"])
def run(request, astronaut_export_run, uav_export_run):
    """(spec, the folder of a small run of that pipeline)."""
    out = astronaut_export_run if request.param == "astronaut" else uav_export_run[0]
    return pipeline_spec(request.param), out


def test_a_spec_names_the_logs_its_run_writes_and_their_schemas(run):
    spec, out = run
    assert find_pipeline(out) is spec
    assert json.loads((out / RUN_FILE).read_text())["pipeline"] == spec.name
    assert sorted(p.name for p in out.glob("*.jsonl")) == sorted(spec.logs)
    assert spec.schema == log_schema(spec.log)
    for log in spec.logs:
        records = list(iter_records(out / log, schema=None))
        assert records and all(problem(r, log_schema(log)) is None and r[spec.key] for r in records)


def test_a_spec_names_the_outputs_its_run_writes(run):
    spec, out = run
    keys = {str(r[spec.key]) for r in iter_records(out / spec.log)}
    features = json.loads((out / spec.geojson).read_text())["features"]
    named = {str(f["properties"][spec.key]) for f in features if spec.key in f["properties"]}
    assert named and named <= keys
    for kind, props in spec.feature_properties.items():
        assert all(set(props) <= set(f["properties"]) for f in features if f["properties"]["kind"] == kind)
    assert (out / spec.gpkg).is_file()
    assert json.loads((out / spec.summary).read_text())
    records = list(iter_records(out / spec.log))
    assert spec.summary_tables(json.loads((out / spec.summary).read_text()))
    assert any(spec.aligner[0] in r for r in records)
    if spec.pair_confidence:
        assert all(spec.pair_confidence in r for r in records if r["status"] != "skipped")
    if spec.correct:
        assert all(spec.correct in r for r in records)
