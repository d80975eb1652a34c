"""Protocol presets: one strict schema (unknown keys name the key and the file), one vocabulary."""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

import pytest

from geoloc.alignment import AlignProtocol
from geoloc.astronaut.protocol import Protocol, load_protocol
from geoloc.config.presets import list_presets, load_preset
from geoloc.config.protocol import PipelineProtocol, resolve_protocol
from geoloc.config.protocol import load_protocol as load_protocol_as
from geoloc.errors import ConfigError, UnknownNameError
from geoloc.uav.protocol import UavProtocol, load_uav_protocol

LOADERS = {
    "astronaut": load_protocol,
    "uav": load_uav_protocol,
    "align": lambda name: load_protocol_as(AlignProtocol, name),
}


def _accepted_by(name) -> list[str]:
    ok = []
    for pipeline, load in LOADERS.items():
        try:
            load(name)
        except ConfigError:
            continue
        ok.append(pipeline)
    return ok


def test_each_shipped_preset_is_valid_for_exactly_one_pipeline_or_holds_only_shared_sections():
    names = list_presets()
    assert {"earthmatch-aims", "earthmatch-exact", "uavloc-m3", "align"} <= set(names)
    shared = {f.name for f in dataclasses.fields(PipelineProtocol)}
    for name in names:
        accepted = _accepted_by(name)
        assert accepted, name
        if len(accepted) > 1:  # only what every pipeline shares: any of them reads it
            assert set(load_preset(name)) <= shared, (name, accepted)
    assert _accepted_by("earthmatch-aims") == ["astronaut"] and _accepted_by("uavloc-m3") == ["uav"]


def test_shipped_values_reach_the_settings():
    exact = load_protocol("earthmatch-exact")
    raw = load_preset("earthmatch-exact")
    for section in ("match", "coregistration", "acceptance"):
        assert getattr(exact, section).to_dict() == {**getattr(exact, section).to_dict(), **raw[section]}
    assert exact.match.method == "ransac" and exact.coregistration.early_stop is False
    uav = resolve_protocol(UavProtocol, "uavloc-m3", {"localize.crop_size": 320})
    raw = load_preset("uavloc-m3")
    config = uav.aligner_config()
    assert uav.aligner == raw["aligner"] and config["aligners"]["sift"] == raw["aligners"]["sift"]
    assert uav.acceptance.min_matches == raw["acceptance"]["min_matches"] == 1000
    assert uav.localize.crop_size == 320 and uav.match.method == raw["match"]["method"]
    assert uav.evaluation.thresholds_m == tuple(float(t) for t in raw["evaluation"]["thresholds_m"])


def test_one_vocabulary_across_protocols():
    common = {"name", "description", "aligner", "aligners", "acceptance", "evaluation"}
    for schema in (Protocol, UavProtocol):
        assert common <= {f.name for f in dataclasses.fields(schema)}


def _variant(tmp_path, name: str, edit) -> str:
    doc = load_preset(name)
    edit(doc)
    path = tmp_path / "variant.toml"
    path.write_text(_toml(doc))
    return str(path)


def _toml(doc: dict) -> str:
    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines, tables = [], []
    for k, v in doc.items():
        (tables if isinstance(v, dict) else lines).append((k, v))
    out = [f"{k} = {value(v)}" for k, v in lines]
    for k, v in tables:
        flat = {kk: vv for kk, vv in v.items() if not isinstance(vv, dict)}
        out.append(f"[{k}]")
        out += [f"{kk} = {value(vv)}" for kk, vv in flat.items()]
        for kk, vv in v.items():
            if isinstance(vv, dict):
                out.append(f'[{k}."{kk}"]')
                out += [f"{a} = {value(b)}" for a, b in vv.items()]
    return "\n".join(out) + "\n"


@pytest.mark.parametrize(
    "name, load, edit, key",
    [
        ("uavloc-m3", load_uav_protocol, lambda d: d.__setitem__("localise", d.pop("localize")), "localise"),
        ("uavloc-m3", load_uav_protocol, lambda d: d["localize"].__setitem__("crop_sise", 512), "crop_sise"),
        (
            "uavloc-m3",
            load_uav_protocol,
            lambda d: d["localize"].__setitem__("min_inlier_ratio", 0.5),
            "min_inlier_ratio",
        ),
        ("earthmatch-aims", load_protocol, lambda d: d.__setitem__("aligner_name", "orb"), "aligner_name"),
        ("earthmatch-aims", load_protocol, lambda d: d["coregistration"].__setitem__("iteration", 2), "iteration"),
        ("earthmatch-aims", load_protocol, lambda d: d["acceptance"].__setitem__("threshold", 3), "threshold"),
    ],
)
def test_unknown_or_misplaced_keys_name_the_key_and_the_file(tmp_path, name, load, edit, key):
    path = _variant(tmp_path, name, edit)
    with pytest.raises(ConfigError) as info:
        load(path)
    assert key in info.value.message and info.value.path == path


@pytest.mark.parametrize("schema", [Protocol, UavProtocol, AlignProtocol], ids=["astronaut", "uav", "align"])
def test_every_protocol_checks_its_aligner_tables_against_the_registry(tmp_path, schema):
    """A ``[aligners.<name>]`` table is checked against that aligner's Config whichever protocol reads it; the
    table of an aligner not registered here is kept as given."""
    path = tmp_path / "mine.toml"
    for table, words in (
        ('max_keypoints = "many"', "[aligners.sift] max_keypoints must be an integer"),
        ("max_keypoint = 10", "[aligners.sift] unknown SiftConfig key(s): max_keypoint"),
    ):
        path.write_text(f"[aligners.sift]\n{table}\n")
        with pytest.raises(ConfigError) as info:
            resolve_protocol(schema, path)
        assert info.value.message.startswith(words) and info.value.path == str(path), info.value.message
    path.write_text("[aligners.not-installed]\nanything = 1\n")
    assert resolve_protocol(schema, path).aligners["not-installed"] == {"anything": 1}


def test_round_trip_of_the_test_writer_is_exact(tmp_path):
    for name in list_presets():
        assert tomllib.loads(_toml(load_preset(name))) == load_preset(name)


@pytest.mark.parametrize(
    "edit, what",
    [
        (lambda d: d.__setitem__("aligner", 3), "aligner"),
        (lambda d: d.__setitem__("localize", 3), "localize"),
        (lambda d: d["localize"].__setitem__("crop_size", 4), "crop_size"),
    ],
)
def test_bad_values_are_config_errors_naming_the_file(tmp_path, edit, what):
    path = _variant(tmp_path, "uavloc-m3", edit)
    with pytest.raises(ConfigError) as info:
        load_uav_protocol(path)
    assert what in info.value.message and info.value.path == path


def test_unknown_preset_names_the_shipped_ones():
    with pytest.raises(UnknownNameError) as info:
        load_preset("no-such-protocol")
    assert "earthmatch-aims" in info.value.hint


def test_invalid_toml_is_a_config_error(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("name = [unclosed\n")
    with pytest.raises(ConfigError) as info:
        load_preset(p)
    assert info.value.path == str(p)


# ------------------------------------------------------------------- values checked from the schema's annotations
UAV_PRESET = (Path(__file__).resolve().parents[2] / "pipelines" / "uavloc-m3.toml").read_text()
ASTRO_PRESET = (Path(__file__).resolve().parents[2] / "pipelines" / "earthmatch-aims.toml").read_text()


@pytest.mark.parametrize(
    "old, new, words",
    [
        ("crop_size = 1024 ", 'crop_size = "1024" ', ["[localize] crop_size must be an integer, got '1024' (str)"]),
        ("crop_size = 1024 ", "crop_size = 1024.7 ", ["[localize] crop_size must be an integer, got 1024.7"]),
        ("min_inliers = 10 ", 'min_inliers = "ten" ', ["[match] min_inliers must be an integer, got 'ten'"]),
        ("threshold = 3.0 ", "threshold = -30.0 ", ["[match] threshold must be > 0, got -30.0"]),
        ("threshold = 3.0 ", "threshold = nan ", ["[match] threshold must be a number (finite), got nan"]),
        (
            'rotation_search = "auto"',
            'rotation_search = "north"',
            ["rotation_search must be none, hint, quarter, auto"],
        ),
        ('rotation_search = "auto"', 'rotation_search = "0,45"', ["45 is not a multiple of 90°"]),
        ("yaw_prior = true", "yaw_prior = 1", ["[localize] yaw_prior must be true or false, got 1"]),
        ("min_inlier_ratio = 0.8", "min_inlier_ratio = 8", ["[acceptance] min_inlier_ratio must be ≤ 1, got 8.0"]),
        ("thresholds_m = [100, 200, 300]", 'thresholds_m = [100, "x"]', ["thresholds_m must be a list of numbers"]),
        ("thresholds_m = [100, 200, 300]", "thresholds_m = [100, -1]", ["thresholds_m must be > 0, got -1.0"]),
        ('aligner = "sift+loretta"', "aligner = 3", ["aligner must be a string, got 3"]),
        ("max_keypoints = 8192", 'max_keypoints = "8192"', ["[aligners.sift] max_keypoints must be an integer"]),
    ],
)
def test_a_wrong_type_or_range_names_the_key_the_expected_type_and_the_file(tmp_path, old, new, words):
    assert old in UAV_PRESET
    path = tmp_path / "mine.toml"
    path.write_text(UAV_PRESET.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_uav_protocol(path)
    assert info.value.path == str(path)
    for w in words:
        assert w in info.value.message, info.value.message


def test_an_astronaut_threshold_below_zero_or_nan_is_refused(tmp_path):
    for value, words in (("-30", "must be ≥ 0, got -30.0"), ("nan", "must be a number (finite)")):
        path = tmp_path / "mine.toml"
        assert "min_inliers = 30 " in ASTRO_PRESET
        path.write_text(ASTRO_PRESET.replace("min_inliers = 30 ", f"min_inliers = {value} "))
        with pytest.raises(ConfigError) as info:
            load_protocol(path)
        assert "[acceptance] min_inliers" in info.value.message and words in info.value.message
        assert info.value.path == str(path)


def test_numbers_are_coerced_to_the_annotated_type(tmp_path):
    path = tmp_path / "mine.toml"
    path.write_text(UAV_PRESET.replace("threshold = 3.0 ", "threshold = 3 "))
    threshold = load_uav_protocol(path).match.threshold
    assert threshold == 3.0 and isinstance(threshold, float)


@pytest.mark.parametrize("load", [load_uav_protocol, load_protocol], ids=["uav", "astronaut"])
def test_an_empty_preset_is_refused(tmp_path, load):
    for text in ("", "# nothing but a comment\n"):
        path = tmp_path / "empty.toml"
        path.write_text(text)
        with pytest.raises(ConfigError) as info:
            load(path)
        assert info.value.path == str(path) and "empty preset" in info.value.message


def test_a_missing_toml_path_is_not_found_not_an_unknown_protocol(tmp_path):
    for missing in (tmp_path / "nope.toml", tmp_path / "sub" / "nope"):
        with pytest.raises(ConfigError) as info:
            load_uav_protocol(missing)
        assert not isinstance(info.value, UnknownNameError)
        assert info.value.message == "preset file not found" and info.value.path == str(missing)
    with pytest.raises(UnknownNameError):
        load_uav_protocol("no-such-protocol")
