"""``geoloc aligners``: every aligner listed with kind, availability and reason."""

from __future__ import annotations

import dataclasses
import json

import pytest

from geoloc.aligners import registry
from geoloc.aligners.base import Aligner, Availability, Correspondences
from geoloc.config.frozen import FrozenConfig


@dataclasses.dataclass(frozen=True)
class _WeightsConfig(FrozenConfig):
    weights: str = "/nonexistent/weights.pt"


class _NeedsWeights(Aligner):
    """An aligner whose availability depends on a weight file, as learned aligners do."""

    kind = "dense"
    Config = _WeightsConfig

    @classmethod
    def availability(cls, config=None):
        import os

        path = (config or cls.Config()).weights
        return Availability(os.path.isfile(path), f"weights not found: {path}")

    def _align(self, query, reference, query_mask, reference_mask):
        return Correspondences.empty()


class _BrokenCheck(_NeedsWeights):
    @classmethod
    def availability(cls, config=None):
        raise RuntimeError("driver exploded")


@pytest.fixture
def extra_aligners():
    registry.register("test-needs-weights")(_NeedsWeights)
    registry.register("test-broken-check")(_BrokenCheck)
    yield
    for name in ("test-needs-weights", "test-broken-check"):
        registry._REGISTERED.pop(name, None)


def test_json_lists_every_aligner(run_cli):
    res = run_cli(["aligners", "--format", "json"])
    assert res.exit_code == 0, res.stderr
    rows = json.loads(res.stdout)
    assert [r["name"] for r in rows] == registry.list_aligners()
    by_name = {r["name"]: r for r in rows}
    for r in rows:
        assert set(r) == {"name", "kind", "available", "reason"}
        assert isinstance(r["available"], bool)
        assert r["available"] or r["reason"]  # an unavailable aligner always says why
    assert by_name["sift"] == {"name": "sift", "kind": "sparse", "available": True, "reason": ""}
    assert by_name["orb"]["available"] is True


def test_unavailable_and_failing_aligners_are_reported(run_cli, extra_aligners):
    rows = {r["name"]: r for r in json.loads(run_cli(["aligners", "--format", "json"]).stdout)}
    assert rows["test-needs-weights"] == {
        "name": "test-needs-weights",
        "kind": "dense",
        "available": False,
        "reason": "weights not found: /nonexistent/weights.pt",
    }
    broken = rows["test-broken-check"]
    assert broken["available"] is False and "driver exploded" in broken["reason"]


def test_table_output(run_cli, extra_aligners):
    res = run_cli(["aligners"])
    assert res.exit_code == 0, res.stderr
    for name in ("sift", "orb", "akaze", "test-needs-weights"):
        assert name in res.stdout
    assert "weights not found" in res.stdout
    assert res.stderr == ""


def test_bad_format_is_a_usage_error(run_cli):
    res = run_cli(["aligners", "--format", "yaml"])
    assert res.exit_code == 2
    assert res.stdout == ""
