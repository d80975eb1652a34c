"""Every registered classical aligner honours the aligner contract (types, shapes, dtypes, configs)."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from geoloc.aligners import Correspondences, DetectorAligner, Features, available, list_aligners
from geoloc.aligners.base import Aligner
from geoloc.aligners.classical import AkazeAligner
from geoloc.aligners.registry import get_aligner_class
from geoloc.errors import AlignerUnavailableError, ConfigError
from geoloc.synthetic import PairCase, make_pair

CLASSICAL = ["sift", "sift-nn", "orb", "akaze"]
DESCRIPTOR = {"sift": (128, np.float32), "sift-nn": (128, np.float32), "orb": (32, np.uint8), "akaze": (61, np.uint8)}


def _require(name):
    status = available(name)
    if not status:
        pytest.skip(f"{name} unavailable: {status.reason}")


@functools.lru_cache(maxsize=None)
def _pair():
    return make_pair(PairCase("c", rotation_deg=20, scale=0.9), size=256)


def test_every_listed_aligner_resolves_to_a_class_of_that_name():
    """The registry's name table against the classes it imports: a name bound to the wrong class fails here."""
    assert set(CLASSICAL) <= set(list_aligners())
    for name in list_aligners():
        try:
            cls = get_aligner_class(name)
        except ImportError:  # an optional dependency is missing: `geoloc aligners` says why
            continue
        assert issubclass(cls, Aligner) and cls.name == name, (name, cls)


@pytest.mark.parametrize("name", CLASSICAL)
def test_class_metadata(name):
    cls = get_aligner_class(name)
    assert issubclass(cls, DetectorAligner)
    assert cls.name == name and cls.kind == "sparse"
    assert dataclasses.is_dataclass(cls.Config)


@pytest.mark.parametrize("name", CLASSICAL)
def test_align_returns_the_contract_types(name):
    _require(name)
    pair = _pair()
    al = get_aligner_class(name)(device="cpu")
    c = al.align(pair.query, pair.reference, query_mask=pair.query_mask)
    assert isinstance(c, Correspondences) and len(c) > 20
    n = len(c)
    assert c.kpts_query.shape == (n, 2) and c.kpts_ref.shape == (n, 2) and c.confidence.shape == (n,)
    assert c.kpts_query.dtype == c.kpts_ref.dtype == c.confidence.dtype == np.float32
    assert ((c.confidence >= 0) & (c.confidence <= 1)).all()
    assert c.query_size == (256, 256) and c.ref_size == (256, 256)
    assert c.warp is None and c.matchability is None and c.affine_prior is None
    assert {"extract", "match", "total"} <= set(c.timing) and c.timing["total"] >= c.timing["match"] >= 0
    for pts in (c.kpts_query, c.kpts_ref):
        assert (pts >= -0.5).all() and (pts <= 255.5).all()


@pytest.mark.parametrize("name", CLASSICAL)
def test_extract_and_match_equal_align(name):
    _require(name)
    pair = _pair()
    al = get_aligner_class(name)()
    fq, fr = al.extract(pair.query, pair.query_mask), al.extract(pair.reference)
    assert isinstance(fq, Features) and fq.image_size == (256, 256)
    dim, dtype = DESCRIPTOR[name]
    assert fq.descriptors.shape == (len(fq), dim) and fq.descriptors.dtype == dtype
    assert fq.keypoints.shape == (len(fq), 2) and fq.keypoints.dtype == np.float32
    assert fq.scores.shape == (len(fq),)
    m = al.match(fq, fr)
    a = al.align(pair.query, pair.reference, query_mask=pair.query_mask)
    np.testing.assert_array_equal(m.kpts_query, a.kpts_query)
    np.testing.assert_array_equal(m.kpts_ref, a.kpts_ref)
    np.testing.assert_array_equal(m.confidence, a.confidence)


@pytest.mark.parametrize("name", CLASSICAL)
def test_rgb_and_uint16_inputs_are_accepted(name):
    _require(name)
    pair = _pair()
    al = get_aligner_class(name)()
    rgb = np.repeat(pair.reference[..., None], 3, axis=2)
    c = al.align(rgb, pair.reference.astype(np.uint16) * 40)
    assert len(c) > 50 and c.query_size == (256, 256)


@pytest.mark.parametrize("name", CLASSICAL)
def test_config_rejects_unknown_keys_and_bad_values(name):
    cls = get_aligner_class(name)
    with pytest.raises(ConfigError):
        cls.Config.from_dict({"no_such_key": 1})
    with pytest.raises(ConfigError):
        cls.Config.from_dict({"max_keypoints": 0})
    with pytest.raises(ConfigError):
        cls.Config.from_dict({"ratio": 1.5})
    with pytest.raises(ConfigError):
        cls({"no_such_key": 1})


@pytest.mark.parametrize("name", CLASSICAL)
def test_config_is_frozen_and_replace_leaves_the_default_alone(name):
    cls = get_aligner_class(name)
    cfg = cls.Config()
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.max_keypoints = 10
    small = cfg.replace(max_keypoints=10)
    assert small.max_keypoints == 10 and cls.Config().max_keypoints == cfg.max_keypoints != 10
    assert cls.Config.from_dict(cfg.to_dict()) == cfg


def test_sift_nn_defaults_differ_from_sift():
    sift, nn = get_aligner_class("sift").Config(), get_aligner_class("sift-nn").Config()
    assert sift.root_sift and sift.mutual and sift.ratio == 0.8
    # EarthMatch's matcher library: SIFT_create(2048), knnMatch k=2, ratio 0.75, no mutual check.
    assert not nn.root_sift and not nn.mutual and nn.ratio == 0.75 and nn.max_keypoints == 2048


def test_unavailable_aligner_raises_with_reason(monkeypatch):
    import cv2

    monkeypatch.delattr(cv2, "AKAZE_create", raising=False)  # as in OpenCV 5, which moved AKAZE to contrib
    status = available("akaze")
    assert not status and "AKAZE" in status.reason
    with pytest.raises(AlignerUnavailableError, match="AKAZE"):
        AkazeAligner()
