import dataclasses

import pytest

from geoloc.astronaut.protocol import load_protocol
from geoloc.demo.astronaut import generate_demo

SMALL = dict(n_queries=3, query_size=256, surround_size=384, n_candidates=3)


@pytest.fixture(scope="session")
def small_demo(tmp_path_factory):
    """3 generated queries × 3 candidates (correct, adjacent, distractor) at 256 px: the fast e2e set."""
    return generate_demo(tmp_path_factory.mktemp("demo") / "eval", seed=0, **SMALL)


@pytest.fixture(scope="session")
def small_calibration_demo(tmp_path_factory):
    return generate_demo(tmp_path_factory.mktemp("demo") / "calib", seed=1, prefix="cal", **SMALL)


@pytest.fixture(scope="session")
def small_protocol():
    p = load_protocol("earthmatch-aims")
    return dataclasses.replace(p, coregistration=p.coregistration.replace(image_size=256))


@pytest.fixture(scope="session")
def every_candidate_protocol(small_protocol):
    """``small_protocol`` verifying every candidate: no stop at a near-certain placement."""
    return dataclasses.replace(small_protocol, coregistration=small_protocol.coregistration.replace(stop_p_correct=0))


@pytest.fixture(scope="session")
def sift(small_protocol):
    from geoloc.localization.cascade import AlignerChain

    return AlignerChain.from_spec("sift", small_protocol.aligners)


@pytest.fixture(scope="session")
def search_demo(tmp_path_factory):
    """The search mode's generated set: the Sentinel-2 basemap and 4 photos of it with their truth."""
    from geoloc.demo.astronaut_search import generate_search_demo

    return generate_search_demo(tmp_path_factory.mktemp("search") / "gen", n_photos=4)
