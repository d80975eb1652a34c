"""Building aligner chains from a spec: one aligner, a cascade, unknown and unavailable names, and the recipe a
worker builds the same chain from."""

from __future__ import annotations

import pickle
import subprocess
import sys

import pytest

from geoloc.aligners import registry
from geoloc.aligners.base import Aligner, Availability
from geoloc.aligners.classical import OrbAligner, SiftAligner
from geoloc.errors import AlignerUnavailableError, ConfigError, UnknownNameError
from geoloc.localization.cascade import AlignerChain, AlignerSpec, ChainEntry


class _NeedsWeights(Aligner):
    @classmethod
    def availability(cls, config=None):
        return Availability(False, "weights not found")

    def _align(self, *a):
        raise AssertionError("never called")


@pytest.fixture
def needs(monkeypatch):
    monkeypatch.setitem(registry._REGISTERED, "needs", _NeedsWeights)
    return "needs"


def _described(chain: AlignerChain) -> list:
    """What makes two chains equal: each entry's name, guidance, aligner class and config, and the mode."""
    entries = [
        (e.name, e.guided, type(e.aligner), e.aligner and e.aligner.config, e.unavailable) for e in chain.entries
    ]
    return [entries, chain.mode]


def test_one_name_is_a_chain_of_that_aligner_with_its_settings():
    chain = AlignerChain.from_spec("sift", {"sift": {"upright": True}, "orb": {"max_keypoints": 10}})
    assert chain.name == "sift" and len(chain.entries) == 1 and chain.mode == "first"
    assert isinstance(chain.aligner, SiftAligner) and chain.aligner.config.upright
    assert chain.aligner is chain.entries[0].aligner and chain.device == "cpu"
    assert (
        AlignerChain.from_spec("orb", {"orb": OrbAligner.Config(max_keypoints=10)}).aligner.config.max_keypoints == 10
    )


def test_a_cascade_builds_each_aligner_in_order_with_its_own_settings():
    chain = AlignerChain.from_spec("orb>sift+sift-nn", {"sift": {"upright": True}}, mode="best")
    assert chain.name == "orb>sift+sift-nn" and chain.mode == "best"
    assert [(e.name, e.guided) for e in chain.entries] == [("orb", False), ("sift", True), ("sift-nn", False)]
    assert [type(a).__name__ for a in chain.aligners] == ["OrbAligner", "SiftAligner", "SiftNNAligner"]
    assert chain.entries[1].aligner.config.upright and not chain.entries[2].aligner.config.upright
    with pytest.raises(ConfigError, match="cascade of 3 aligners"):
        _ = chain.aligner


@pytest.mark.parametrize("spec", ["no-such-aligner", "sift+no-such-aligner", "no-such-aligner>sift"])
def test_an_unknown_name_raises_in_any_position(spec):
    with pytest.raises(UnknownNameError, match="no-such-aligner"):
        AlignerChain.from_spec(spec)


def test_a_bad_mode_or_config_raises():
    with pytest.raises(ConfigError, match="cascade mode"):
        AlignerChain.from_spec("sift+orb", mode="fastest")
    with pytest.raises(ConfigError, match="no_such_key"):
        AlignerChain.from_spec("sift", {"sift": {"no_such_key": 1}})


def test_an_unavailable_aligner_raises_alone_and_is_a_reason_in_a_cascade(needs):
    with pytest.raises(AlignerUnavailableError, match="weights not found"):
        AlignerChain.from_spec(needs)
    chain = AlignerChain.from_spec(f"{needs}+sift")
    assert chain.name == "needs+sift" and [type(a) for a in chain.aligners] == [SiftAligner]
    assert chain.entries[0].aligner is None and "weights not found" in chain.entries[0].unavailable
    with pytest.raises(AlignerUnavailableError, match="no aligner of needs>needs is available"):
        AlignerChain.from_spec(f"{needs}>{needs}")


def test_the_recipe_builds_an_equal_chain_anywhere():
    configs = {"sift": {"upright": True}, "akaze": {"max_keypoints": 5}}
    recipe = AlignerSpec.of(" orb > sift ", configs, "cpu", "best")
    assert recipe.name == "orb>sift" and recipe.mode == "best" and recipe.device == "cpu"
    assert recipe == AlignerSpec.of("orb>sift", {"sift": {"upright": True}, "orb": {}}, "cpu", "best")
    built = recipe.create()
    assert _described(built) == _described(AlignerChain.from_spec("orb>sift", configs, "cpu", "best"))
    copy = pickle.loads(pickle.dumps(recipe))
    assert copy == recipe and hash(copy) == hash(recipe)
    described = AlignerSpec.from_aligner(built)  # a built chain, described again: the same chain again
    assert _described(described.create()) == _described(built)
    assert AlignerSpec.from_aligner(described.create()) == described
    alone = AlignerSpec.from_aligner(SiftAligner({"upright": True}))  # a bare aligner: a chain of one
    assert alone.name == "sift" and alone.create().aligner.config.upright


def test_the_recipe_checks_every_name_config_and_mode_before_building():
    AlignerSpec.of("sift+orb", {"orb": {"max_keypoints": 100}}).check()
    with pytest.raises(UnknownNameError):
        AlignerSpec.of("sift+no-such-aligner").check()
    with pytest.raises(ConfigError, match="no_such_key"):
        AlignerSpec.of("sift+orb", {"orb": {"no_such_key": 1}}).check()
    with pytest.raises(ConfigError, match="cascade mode"):
        AlignerSpec.of("sift+orb", mode="fastest").check()


def test_device_auto_is_left_to_the_aligners_that_use_one():
    """A classical chain on ``"auto"`` never imports torch: only an aligner that uses a device resolves it."""
    code = (
        "import sys; from geoloc.localization.cascade import AlignerChain; "
        "chain = AlignerChain.from_spec('sift+orb', device='auto'); print(chain.device, 'torch' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.split() == ["auto", "False"]


class _SearchesItsPose(OrbAligner):
    """Like loretta: searches its orientation and scale itself, and can be put at a known pose."""

    name = "searching"
    known = None

    def at_known_pose(self, rotation_deg=0.0, reference_over_query=None):
        posed = _SearchesItsPose()
        posed.known = (rotation_deg, reference_over_query)
        return posed


def test_posed_puts_an_aligner_that_searches_its_pose_first_at_the_previous_aligners_placement():
    sift, orb, searching = SiftAligner(), OrbAligner(), _SearchesItsPose()
    entries = [ChainEntry("sift", sift), ChainEntry("orb", orb), ChainEntry("searching", searching)]
    posed = AlignerChain(entries, mode="best").posed()
    assert [(e.name, e.pose_from, e.aligner) for e in posed.entries] == [
        ("sift", "", sift),
        ("orb", "", orb),
        ("searching@orb", "orb", searching),
        ("searching", "", searching),
    ]
    assert posed.mode == "best"
    # the pose comes from the last aligner before it that does not take one (after a yaw's orientation, say)
    yawed = AlignerChain(
        [ChainEntry("sift", sift), ChainEntry("searching@yaw", searching.at_known_pose(30.0)), entries[2]]
    ).posed()
    assert [(e.name, e.pose_from) for e in yawed.entries] == [
        ("sift", ""),
        ("searching@yaw", ""),
        ("searching@sift", "sift"),
        ("searching", ""),
    ]
    # first in the chain, guided (it starts from the placement already) or at a known pose: nothing to add
    for chain in (
        AlignerChain([ChainEntry("searching", searching), ChainEntry("sift", sift)]),
        AlignerChain([ChainEntry("sift", sift), ChainEntry("searching", searching, guided=True)]),
        AlignerChain([ChainEntry("sift", sift), ChainEntry("searching@yaw", searching.at_known_pose(30.0))]),
    ):
        assert chain.posed().entries == chain.entries
