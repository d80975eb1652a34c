"""``[match]``: the rotation search's vocabulary, and its values checked when the section is built."""

from __future__ import annotations

import pytest

from geoloc.config.match import MatchSettings, parse_rotation_search
from geoloc.errors import ConfigError


def test_parse_rotation_search():
    for mode in ("none", "hint", "quarter", "auto"):
        assert parse_rotation_search(mode.upper()) == mode
    assert parse_rotation_search("0, 180") == (0.0, 180.0)
    assert parse_rotation_search("270,-90,90") == (270.0, 90.0)
    for bad, words in (
        ("45", "not a multiple of 90"),
        ("north", "must be none, hint, quarter, auto"),
        ("", "must be none"),
        ("all", "is now 'quarter'"),
    ):
        with pytest.raises(ConfigError) as info:
            parse_rotation_search(bad)
        assert words in info.value.message


def test_match_settings_refuse_an_unknown_method_photometric_or_rotation_search():
    for values, words in (
        ({"method": "lsq"}, "method must be magsac, ransac or lmeds"),
        ({"photometric": "sepia"}, "photometric must be one of none, clahe, standardize, gradient"),
        ({"rotation_search": "all"}, "is now 'quarter'"),
    ):
        with pytest.raises(ConfigError) as info:
            MatchSettings.from_dict(values)
        assert words in info.value.message, info.value.message
