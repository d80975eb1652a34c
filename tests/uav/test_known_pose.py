"""The yaw prior with an aligner that searches quarter turns itself (loretta): the orientation the frame's yaw gives
instead of the search, and the search again where that placement is not accepted."""

import math

import pytest

from geoloc.localization.cascade import AlignerChain, ChainEntry
from geoloc.localization.record import Status, distance_m
from geoloc.uav.localize import known_pose


class _Turning:
    """Stands for loretta: it can take a known orientation (and says with which arguments it was given one)."""

    name = "turning"
    rotation_period_deg = 90.0

    def __init__(self, given=None):
        self.given = given

    def at_known_pose(self, rotation_deg, reference_over_query=None):
        return _Turning((rotation_deg, reference_over_query))


class _Sparse:
    def __init__(self, name, period):
        self.name, self.rotation_period_deg = name, period


def _chain(*aligners):
    return AlignerChain([ChainEntry(a.name, a) for a in aligners])


def test_the_frame_stays_as_it_is_beside_rotation_invariant_aligners_and_turns_north_up_otherwise():
    chain, hint = known_pose(_chain(_Sparse("sift", 0.0), _Turning()), 250.0, 2.0)
    assert hint == 0.0 and chain.entries[1].aligner.given == (250.0, 2.0)
    assert [e.name for e in chain.entries] == ["sift", "turning@yaw", "turning"]  # then its own search
    assert chain.entries[2].aligner.given is None
    # an aligner that needs the frame upright: north-up for all, and the frame's canvas spans more ground
    chain, hint = known_pose(_chain(_Sparse("xfeat", 360.0), _Turning()), 30.0, 2.0)
    assert hint == -30.0 and chain.entries[1].aligner.given[0] == 0.0
    assert chain.entries[1].aligner.given[1] == pytest.approx(2.0 / (math.cos(math.radians(30)) + 0.5))
    assert known_pose(_chain(_Sparse("sift", 0.0)), 30.0) is None
    single, hint = known_pose(_Turning(), 90.0)
    assert hint == 0.0 and single.entries[0].aligner.given == (90.0, None)


@pytest.fixture(scope="module")
def frame(uav_demo):
    from geoloc.uav.localize import read_frame
    from geoloc.uav.region import load_region

    root, cfg = uav_demo
    f = load_region(root, cfg.region).frames[0]
    return f, load_region(root, cfg.region).tiles.select(f.id, f.lon, f.lat), read_frame(f.path), cfg


def test_a_frame_with_its_yaw_is_placed_at_that_orientation_and_a_wrong_yaw_is_searched(frame):
    """The real loretta on a generated frame: at its recorded yaw, one orientation and a valid placement as close
    to the annotated centre as the sift test asks (2 % of the footprint width); with the yaw 90° off, that
    placement is not accepted and the search places the frame all the same."""
    from geoloc.aligners.loretta import LorettaAligner
    from geoloc.localization import AcceptancePolicy
    from geoloc.uav.frames import Pose
    from geoloc.uav.localize import localize_frame
    from geoloc.uav.protocol import load_uav_protocol

    f, tile, image, cfg = frame
    p = load_uav_protocol("uavloc-m3")
    width_m = 2 * (f.alt - 30.0) * math.tan(math.radians(cfg.fov_deg / 2))  # 30 m: the demo's ground elevation
    localize = p.localize.replace(yaw_prior=True)
    args = (LorettaAligner(), localize, p.match, AcceptancePolicy.from_settings(p.acceptance))
    at_yaw = localize_frame(image, tile, Pose(f.lon, f.lat, yaw=f.yaw), *args)
    assert [(a.aligner, a.status) for a in at_yaw.attempts] == [("loretta@yaw", Status.LOCALIZED)], at_yaw.reason
    assert at_yaw.status == Status.LOCALIZED and at_yaw.aligner == "loretta"
    assert distance_m(at_yaw.placement.centre_lonlat, f.truth_lonlat) < 0.02 * width_m
    off = localize_frame(image, tile, Pose(f.lon, f.lat, yaw=(f.yaw + 90.0) % 360.0), *args)
    assert [a.aligner for a in off.attempts] == ["loretta@yaw", "loretta"] and off.attempts[
        0
    ].status != Status.LOCALIZED
    assert off.status == Status.LOCALIZED, off.reason
    assert distance_m(off.placement.centre_lonlat, f.truth_lonlat) < 0.02 * width_m


def test_a_frame_without_yaw_gets_loretta_at_the_pose_of_sifts_placement_before_any_search(frame):
    """The default cascade on a frame whose yaw is unknown: sift places it (made not to be accepted here, as on
    the aerial tiles' farmland), loretta runs at the turn and scale of that placement, is accepted there and does
    not search."""
    from geoloc.localization import AcceptancePolicy
    from geoloc.localization.acceptance import FixedRule
    from geoloc.uav.frames import Pose
    from geoloc.uav.localize import localize_frame
    from geoloc.uav.protocol import load_uav_protocol

    f, tile, image, cfg = frame
    p = load_uav_protocol("uavloc-m3")
    width_m = 2 * (f.alt - 30.0) * math.tan(math.radians(cfg.fov_deg / 2))
    policy = AcceptancePolicy.from_settings(p.acceptance)
    policy = AcceptancePolicy(policy.default, {**policy.rules, "sift": FixedRule(min_inliers=10**9)})
    chain = AlignerChain.from_spec(p.aligner, p.aligners)
    assert p.aligner == "sift+loretta"
    loc = localize_frame(image, tile, Pose(f.lon, f.lat, yaw=None), chain, p.localize, p.match, policy)
    assert [(a.aligner, a.status) for a in loc.attempts] == [
        ("sift", Status.WEAK),
        ("loretta@sift", Status.LOCALIZED),
    ], loc.reason
    assert loc.aligner == "loretta" and distance_m(loc.placement.centre_lonlat, f.truth_lonlat) < 0.02 * width_m
