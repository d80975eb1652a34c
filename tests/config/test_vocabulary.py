"""One vocabulary: the rotation search, ``[match]`` and ``[acceptance]`` are defined once and read the same way by
every protocol; the command line meets a preset in one function; keys of earlier versions fail with their new
name; the model's and the trainer's Python presets are read as strictly as the TOML ones."""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from pathlib import Path

import jsonschema
import pytest

from geoloc.astronaut.protocol import Protocol, load_protocol
from geoloc.config.acceptance import AcceptanceSettings
from geoloc.config.match import MatchSettings
from geoloc.config.presets import list_presets, load_preset
from geoloc.config.protocol import RENAMED_KEYS, resolve_protocol
from geoloc.errors import ConfigError, UnknownNameError
from geoloc.localization.acceptance import AcceptancePolicy, FixedRule
from geoloc.uav.protocol import UavProtocol, load_uav_protocol

ROOT = Path(__file__).resolve().parents[2]
#: The shipped preset each earlier section belongs to.
PRESET_OF = {"coregistration": "earthmatch-aims", "localize": "uavloc-m3"}
SCHEMAS = (Protocol, UavProtocol)


def _preset_with(tmp_path, name: str, section: str, line: str) -> Path:
    text = (ROOT / "pipelines" / f"{name}.toml").read_text()
    assert f"\n[{section}]\n" in text
    path = tmp_path / "old.toml"
    path.write_text(text.replace(f"\n[{section}]\n", f"\n[{section}]\n{line}\n", 1))
    return path


@pytest.mark.parametrize("old, new", sorted(RENAMED_KEYS.items()))
def test_a_key_of_an_earlier_version_is_refused_with_its_new_name(tmp_path, old, new):
    section, key = old.split(".")
    for name in [PRESET_OF[section]] if section in PRESET_OF else ["earthmatch-aims", "uavloc-m3"]:
        path = _preset_with(tmp_path, name, section, f"{key} = 1")
        with pytest.raises(ConfigError) as info:
            load_uav_protocol(path) if name == "uavloc-m3" else load_protocol(path)
        to_section, to_key = new.split(".")
        assert info.value.message == f"[{section}] {key} is now [{to_section}] {to_key}"
        assert info.value.path == str(path)


def test_the_new_names_are_the_keys_the_presets_read():
    for new in RENAMED_KEYS.values():
        section, key = new.split(".")
        assert key in {
            f.name for f in dataclasses.fields({"match": MatchSettings, "acceptance": AcceptanceSettings}[section])
        }


def test_an_earlier_rotation_mode_is_refused_with_its_new_name(tmp_path):
    text = (
        (ROOT / "pipelines" / "uavloc-m3.toml")
        .read_text()
        .replace('rotation_search = "auto"', 'rotation_search = "all"')
    )
    path = tmp_path / "old.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_uav_protocol(path)
    assert "rotation_search 'all' is now 'quarter'" in info.value.message and info.value.path == str(path)


def test_every_protocol_reads_match_and_acceptance_with_the_one_class_and_no_other_section_repeats_them():
    shared = {"match": MatchSettings, "acceptance": AcceptanceSettings}
    for schema in SCHEMAS:
        hints = typing.get_type_hints(schema)
        assert {k: hints[k] for k in shared} == shared
        for f in dataclasses.fields(schema):
            if f.name in shared or not dataclasses.is_dataclass(hints[f.name]):
                continue
            own = {g.name for g in dataclasses.fields(hints[f.name])}
            for section, cls in shared.items():
                assert not own & {g.name for g in dataclasses.fields(cls)}, (schema.__name__, f.name, section)


def test_the_acceptance_section_is_the_rule_it_applies():
    uav = load_uav_protocol("uavloc-m3")
    rule = AcceptancePolicy.from_settings(uav.acceptance).rule("sift")
    assert type(rule) is FixedRule
    assert rule.to_dict() == {k: float(v) for k, v in load_preset("uavloc-m3")["acceptance"].items()}
    ev = {"matches": 1200.0, "inliers": 1000.0, "inlier_ratio": 0.83, "pair_confidence": None}
    assert rule.judge(ev)[:2] == (True, "")
    assert rule.judge({**ev, "matches": 900.0})[:2] == (False, "900 correspondences < 1000")
    # Changes make another rule and leave the section as it is (the calibration split accepts nothing).
    assert FixedRule.from_settings(uav.acceptance, min_inliers=math.inf).min_inliers == math.inf
    assert uav.acceptance.min_inliers == 10


def test_shipped_presets_follow_the_preset_schema():
    schema = json.loads((ROOT / "data_specs" / "preset.schema.json").read_text())
    for name in list_presets():
        jsonschema.validate(tomllib.loads((ROOT / "pipelines" / f"{name}.toml").read_text()), schema)
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({"match": {"rotations": "all"}}, schema)


def test_a_partial_section_keeps_the_protocols_defaults(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text('aligner = "orb"\n[match]\nthreshold = 2.0\n[acceptance]\nmin_matches = 50\n')
    uav = load_uav_protocol(path)
    assert uav.match == UavProtocol().match.replace(threshold=2.0)
    assert uav.acceptance == UavProtocol().acceptance.replace(min_matches=50)
    astro = load_protocol(path)
    assert astro.match.min_inliers == 1 and astro.acceptance.min_inliers == 30  # the astronaut defaults


def test_resolve_protocol_merges_the_command_line_into_the_preset():
    base = load_uav_protocol("uavloc-m3")
    assert resolve_protocol(UavProtocol, "uavloc-m3") == base
    assert resolve_protocol(UavProtocol, None, {"aligner": None, "match.rotation_search": None}) == base
    run = resolve_protocol(
        UavProtocol,
        base,
        {
            "aligner": "orb",
            "cascade": "best",
            "localize.crop_size": 640,
            "match.rotation_search": "quarter",
            "export.formats": "geotiff",
        },
    )
    assert (run.aligner, run.cascade, run.localize.crop_size) == ("orb", "best", 640)
    assert run.match == base.match.replace(rotation_search="quarter")
    assert run.export.enabled and run.acceptance == base.acceptance and run.aligners == base.aligners
    for overrides, words in (
        ({"match.rotation_search": "all"}, "rotation_search 'all' is now 'quarter'"),
        ({"localize.crop_size": 4}, "[localize] crop_size must be ≥ 16"),
        ({"localize.crop_sise": 512}, "unknown LocalizeConfig key(s): crop_sise"),
        ({"match.rotations": "all"}, "unknown MatchSettings key(s): rotations"),
        ({"localise.crop_size": 512}, "unknown setting 'localise.crop_size'"),
        ({"aligner": 3}, "aligner must be a string"),
    ):
        with pytest.raises(ConfigError) as info:
            resolve_protocol(UavProtocol, base, overrides)
        assert words in info.value.message, info.value.message
    astro = resolve_protocol(Protocol, None, {"aligner": "sift", "match.rotation_search": "hint"})
    assert astro.name == "earthmatch-aims" and astro.aligner == "sift" and astro.match.rotation_search == "hint"


def test_the_old_cli_spellings_are_usage_errors(run_cli):
    res = run_cli(["uav", "--rotations", "all"])
    assert res.exit_code == 2 and "--rotations" in res.stderr
    res = run_cli(["uav", "--rotation-search", "all"])
    assert res.exit_code == 2 and "is now 'quarter'" in " ".join(res.stderr.replace("│", " ").split())


def test_the_model_and_trainer_presets_are_read_as_strictly_as_the_toml_ones():
    from geoloc.models.loretta.config import preset
    from geoloc.training.config import train_preset

    assert train_preset("loretta-s-cpu", steps_1=7).steps_1 == 7
    assert preset("loretta-s").backbone == "xfeat"
    for load, name in ((train_preset, "loretta-s-cpu"), (preset, "loretta-s")):
        with pytest.raises(ConfigError) as info:
            load(name, no_such_key=1)
        assert "no_such_key" in info.value.message and name in info.value.path
        with pytest.raises(UnknownNameError) as info:
            load("no-such-preset")
        assert name in info.value.hint
    with pytest.raises(ConfigError) as info:
        train_preset("loretta-s-cpu", steps_1="many")
    assert "steps_1 must be an integer" in info.value.message
