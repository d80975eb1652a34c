import dataclasses

import numpy as np
import pytest

from geoloc.config.frozen import FrozenConfig, setting
from geoloc.errors import ConfigError


@dataclasses.dataclass(frozen=True)
class _Cfg(FrozenConfig):
    size: int = 512
    sizes: tuple = (1, 2)
    name: str = "x"


def test_unknown_key_rejected_with_known_keys_in_hint():
    with pytest.raises(ConfigError) as info:
        _Cfg.from_dict({"size": 3, "sise": 4})
    assert "sise" in str(info.value)
    assert "size" in info.value.hint
    assert isinstance(info.value, TypeError)


def test_from_dict_coerces_lists_and_replace_returns_new_object():
    cfg = _Cfg.from_dict({"sizes": [3, 4]})
    assert cfg.sizes == (3, 4)
    other = cfg.replace(size=1024)
    assert other.size == 1024 and cfg.size == 512
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.size = 1  # type: ignore[misc]


@dataclasses.dataclass(frozen=True)
class _Typed(FrozenConfig):
    size: int = setting(512, ge=16)
    ratio: float = setting(0.5, ge=0, le=1)
    scale: float | None = setting(None, gt=0)
    flag: bool = False
    pair: tuple[int, int] = (1, 2)
    steps: tuple[float, ...] = setting((1.0,), gt=0)
    either: tuple | int = 3


@pytest.mark.parametrize(
    "values, words",
    [
        ({"size": "512"}, "size must be an integer, got '512' (str)"),
        ({"size": 512.5}, "size must be an integer, got 512.5 (float)"),
        ({"size": True}, "size must be an integer, got True (bool)"),
        ({"size": 8}, "size must be ≥ 16, got 8"),
        ({"ratio": float("nan")}, "ratio must be a number (finite), got nan"),
        ({"ratio": float("inf")}, "ratio must be a number (finite), got inf"),
        ({"ratio": 1.5}, "ratio must be ≤ 1, got 1.5"),
        ({"scale": -1}, "scale must be > 0, got -1.0"),
        ({"scale": "big"}, "scale must be a number or none, got 'big'"),
        ({"flag": 1}, "flag must be true or false, got 1 (int)"),
        ({"pair": [1]}, "pair must be a list of 2 (an integer, an integer), got [1]"),
        ({"steps": [1, "x"]}, "steps must be a list of numbers, got [1, 'x']"),
        ({"steps": [1, 0]}, "steps must be > 0, got 0.0"),
        ({"either": "x"}, "either must be a list or an integer, got 'x'"),
    ],
)
def test_values_are_checked_against_the_annotation_and_the_declared_range(values, words):
    with pytest.raises(ConfigError) as info:
        _Typed.from_dict(values)
    assert info.value.message.startswith(words), info.value.message


def test_checked_values_are_coerced_to_the_annotated_type():
    cfg = _Typed.from_dict(
        {"size": np.int64(64), "ratio": 1, "scale": 2, "steps": [1, 2], "pair": [3, 4], "either": [5]}
    )
    assert (cfg.size, cfg.ratio, cfg.scale, cfg.steps, cfg.pair, cfg.either) == (64, 1.0, 2.0, (1.0, 2.0), (3, 4), (5,))
    assert type(cfg.size) is int and type(cfg.ratio) is float and type(cfg.steps[0]) is float
    assert cfg.replace(scale=None).scale is None
