import importlib.metadata
import subprocess
import sys

import numpy as np
import pytest

from geoloc.aligners import Correspondences, list_aligners, registry
from geoloc.aligners.base import Aligner
from geoloc.config.frozen import FrozenConfig
from geoloc.errors import AlignerUnavailableError, UnknownNameError


class _Echo(Aligner):
    """Matches every pixel of a 4-point grid to itself (a tiny aligner for registry tests)."""

    kind = "dense"

    def _align(self, query, reference, query_mask, reference_mask):
        pts = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], np.float32)
        return Correspondences(pts, pts, np.ones(4))


class _NeedsWeights(Aligner):
    @classmethod
    def availability(cls, config=None):
        from geoloc.aligners.base import Availability

        return Availability(False, "weights not found at /nowhere.pt")

    def _align(self, *a):
        raise AssertionError("never called")


def test_unknown_name_lists_known_ones():
    with pytest.raises(UnknownNameError) as info:
        registry.get_aligner_class("no-such-aligner")
    assert "sift" in info.value.hint
    assert isinstance(info.value, KeyError)


def test_entry_point_aligners_are_found(monkeypatch):
    ep = importlib.metadata.EntryPoint("echo-test", f"{__name__}:_Echo", "geoloc.aligners")
    monkeypatch.setattr(registry, "_entry_points", lambda: {"echo-test": ep})
    monkeypatch.setattr(registry, "_REGISTERED", {})
    assert "echo-test" in list_aligners()
    image = np.zeros((8, 8), np.uint8) + 7
    result = registry.get_aligner_class("echo-test")().align(image, image)
    assert len(result) == 4 and result.query_size == (8, 8) and "total" in result.timing


def test_unavailable_aligner_reports_reason(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTERED", {"needs": _NeedsWeights})
    status = registry.available("needs")
    assert not status and "weights not found" in status.reason
    with pytest.raises(AlignerUnavailableError, match="weights not found"):
        registry.get_aligner_class("needs")()


def test_config_type_is_checked():
    import dataclasses

    @dataclasses.dataclass(frozen=True)
    class EchoConfig(FrozenConfig):
        n: int = 4

    @dataclasses.dataclass(frozen=True)
    class OtherConfig(FrozenConfig):
        m: int = 1

    class Typed(_Echo):
        Config = EchoConfig

    assert Typed({"n": 5}).config == EchoConfig(5)
    with pytest.raises(TypeError):
        Typed({"m": 5})  # unknown key
    with pytest.raises(TypeError, match="config must be EchoConfig"):
        Typed(OtherConfig())


def test_registry_import_is_light():
    code = "import geoloc.aligners, geoloc.cli.main, sys; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"
