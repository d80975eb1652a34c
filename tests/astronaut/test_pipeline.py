import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import shape
from typer.testing import CliRunner

from geoloc.astronaut import layout
from geoloc.astronaut.dataset import CAMERA_FILE
from geoloc.astronaut.pipeline import run_astronaut
from geoloc.astronaut.protocol import load_protocol
from geoloc.demo.astronaut import GENERATOR_VERSION, DemoParams, ensure_demo
from geoloc.errors import InputError
from geoloc.localization.record import SCHEMA_VERSION, Status
from geoloc.run.loop import RunOptions

TIMING = {"seconds", "aligner_s"}


def _lines(path):
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def _strip(recs):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in recs]


@pytest.fixture(scope="module")
def full_run(small_demo, small_protocol, sift, tmp_path_factory):
    out = tmp_path_factory.mktemp("full")
    return run_astronaut(
        small_demo, out_dir=out, protocol=small_protocol, aligner=sift, options=RunOptions(plot_dir=out / "plots")
    )


def test_end_to_end_on_generated_set(full_run, small_demo, validate_spec):
    out = full_run.out_dir
    truth = json.loads((small_demo / "demo.json").read_text())["queries"]
    recs = _lines(out / "queries.jsonl")
    assert [r["query_id"] for r in recs] == [t["query_id"] for t in truth]
    for r in recs:
        validate_spec(r, "astronaut-query-record")
        assert r["status"] == "localized" and r["success"], r
        assert r["iou"] > 0.9 and r["centre_error_m"] < 200
        assert set(r["tags"]) >= {"all"} and len(r["tags"]) == 4
    cands = _lines(out / "candidates.jsonl")
    assert len(cands) == sum(len(t["candidates"]) for t in truth)
    for c in cands:
        validate_spec(c, "astronaut-candidate-record")
        assert c["status"] == Status.LOCALIZED or c["reason"]
    summary = json.loads((out / "summary.json").read_text())
    validate_spec(summary, "astronaut-summary")
    assert summary["schema_version"] == json.loads((out / "run.json").read_text())["schema_version"] == SCHEMA_VERSION
    assert summary["subsets"][0]["all"] == {"success": 3, "n": 3, "pct": 100.0}
    fc = json.loads((out / "footprints.geojson").read_text())
    kinds = [f["properties"]["kind"] for f in fc["features"]]
    assert kinds.count("footprint") == 3 and kinds.count("truth") == 3
    for f in fc["features"]:
        if f["properties"]["kind"] == "footprint":
            assert shape(f["geometry"]).is_valid
            assert {
                "mrf",
                "rank",
                "aligner",
                "inliers",
                "inlier_ratio",
                "iterations",
                "success",
                "tags",
                "centre",
            } <= set(f["properties"])
    assert sorted(p.name for p in (out / "plots").iterdir()) == [f"{t['query_id']}.png" for t in truth]


def test_resume_after_interruption_gives_the_same_results(full_run, small_demo, small_protocol, sift, tmp_path):
    out = tmp_path / "resumed"
    run_astronaut(
        small_demo, out_dir=out, protocol=small_protocol, aligner=sift, options=RunOptions(limit=1)
    )  # "killed" after 1
    # A crash while writing the next query: its candidate lines made it, the query line is torn.
    with open(out / "candidates.jsonl", "a") as fh:
        fh.write(json.dumps({"query_id": "demo-01", "rank": 0, "status": "error", "reason": "stale"}) + "\n")
    with open(out / "queries.jsonl", "a") as fh:
        fh.write('{"query_id": "demo-01", "stat')
    res = run_astronaut(small_demo, out_dir=out, protocol=small_protocol, aligner=sift, options=RunOptions(resume=True))
    assert _strip(_lines(out / "queries.jsonl")) == _strip(_lines(full_run.out_dir / "queries.jsonl"))
    assert _strip(_lines(out / "candidates.jsonl")) == _strip(_lines(full_run.out_dir / "candidates.jsonl"))
    a = json.loads((out / "footprints.geojson").read_text())
    b = json.loads((full_run.out_dir / "footprints.geojson").read_text())
    assert a["features"] == b["features"]
    assert res.summary["subsets"] == full_run.summary["subsets"]
    with pytest.raises(InputError, match="different aligner"):
        from geoloc.localization.cascade import AlignerChain

        run_astronaut(
            small_demo,
            out_dir=out,
            protocol=small_protocol,
            aligner=AlignerChain.from_spec("sift-nn", small_protocol.aligners),
            options=RunOptions(resume=True),
        )


def test_bad_input_gets_a_status_and_the_run_continues(
    small_demo, every_candidate_protocol, sift, tmp_path, validate_spec
):
    root = tmp_path / "bad"
    good = root / "good"
    shutil.copytree(small_demo / "demo-00", good)
    shutil.copy(small_demo / CAMERA_FILE, root / CAMERA_FILE)
    photo = next(p for p in good.iterdir() if p.name.startswith("@"))
    # a candidate that cannot be georeferenced (name corners disagree with its tile id) …
    c0 = next(p for p in good.iterdir() if p.name.startswith("pred_0_"))
    n = layout.parse_candidate_name(c0.name)
    shutil.copy(
        c0, good / c0.name.replace("pred_0_", "pred_7_").replace(f"{n.z}_{n.row:04d}_", f"{n.z}_{n.row + 9:04d}_")
    )
    # … an unreadable one, a featureless one and a malformed name
    (good / c0.name.replace("pred_0_", "pred_8_")).write_bytes(b"not a jpeg")
    (good / c0.name.replace("pred_0_", "pred_6_")).write_bytes(c0.read_bytes()[: c0.stat().st_size // 2])
    import cv2

    cv2.imwrite(str(good / c0.name.replace("pred_0_", "pred_9_")), np.full((384, 384, 3), 90, np.uint8))
    (good / "pred_5__big_img__rot0__@garbage@.jpg").write_bytes(c0.read_bytes())
    (root / "no-candidates").mkdir()
    shutil.copy(photo, root / "no-candidates" / photo.name)
    (root / "bad-name").mkdir()
    shutil.copy(photo, root / "bad-name" / "@1@2@3@x@.jpg")
    (root / "unreadable").mkdir()
    (root / "unreadable" / photo.name).write_bytes(b"\xff\xd8 truncated")
    shutil.copy(c0, root / "unreadable" / c0.name)

    res = run_astronaut(root, out_dir=tmp_path / "out", protocol=every_candidate_protocol, aligner=sift)
    by_id = {r["query_id"]: r for r in _lines(tmp_path / "out" / "queries.jsonl")}
    assert set(by_id) == {"good", "no-candidates", "bad-name", "unreadable"}
    assert by_id["good"]["status"] == "localized" and by_id["good"]["success"]
    assert "no candidates" in by_id["no-candidates"]["reason"]
    assert by_id["bad-name"]["status"] == "error" and "malformed query file name" in by_id["bad-name"]["reason"]
    assert by_id["unreadable"]["status"] == "error" and by_id["unreadable"]["reason"].startswith("query photo")
    assert {k: r["reason_code"] for k, r in by_id.items()} == {
        "good": None,
        "no-candidates": "bad_input",
        "bad-name": "bad_input",
        "unreadable": "bad_input",
    }
    assert "truncated JPEG file" in by_id["unreadable"]["reason"]
    cands = {(c["query_id"], c["rank"]): c for c in _lines(tmp_path / "out" / "candidates.jsonl")}
    assert cands[("good", 7)]["status"] == "error" and "disagree with tile" in cands[("good", 7)]["reason"]
    assert cands[("good", 8)]["status"] == "error" and "not a readable raster" in cands[("good", 8)]["reason"]
    assert cands[("good", 6)]["status"] == "error" and "truncated JPEG file" in cands[("good", 6)]["reason"]
    assert cands[("good", 9)]["status"] == Status.NOT_LOCALIZED and cands[("good", 9)]["reason_code"] == "no_homography"
    assert cands[("good", 5)]["status"] == "error" and "malformed candidate" in cands[("good", 5)]["reason"]
    assert cands[("unreadable", 0)]["status"] == "error"
    assert res.summary["query_status"] == {"localized": 1, "error": 3}
    validate_spec(res.summary, "astronaut-summary")


def test_cli_exit_codes_and_json(small_demo, tmp_path):
    from geoloc.cli.main import app

    preset = (Path(__file__).resolve().parents[2] / "pipelines" / "earthmatch-aims.toml").read_text()
    proto = tmp_path / "small.toml"
    proto.write_text(preset.replace("image_size = 512", "image_size = 256"))
    runner = CliRunner()
    ok = runner.invoke(
        app,
        [
            "astronaut",
            "--queries",
            str(small_demo),
            "--out",
            str(tmp_path / "o"),
            "--protocol",
            str(proto),
            "--format",
            "json",
            "--limit",
            "1",
            "--device",
            "cpu",
        ],
    )
    assert ok.exit_code == 0, ok.output
    summary = json.loads(ok.stdout[ok.stdout.index("{") :])
    assert summary["queries"] == 1 and summary["aligner"] == load_protocol(proto).aligner == "sift+xfeat"
    missing = runner.invoke(app, ["astronaut", "--queries", str(tmp_path / "nowhere"), "--out", str(tmp_path / "m")])
    assert missing.exit_code == 1
    unknown = runner.invoke(
        app, ["astronaut", "--queries", str(small_demo), "--aligner", "no-such-aligner", "--out", str(tmp_path / "u")]
    )
    assert unknown.exit_code == 1 and "unknown aligner" in unknown.output


def test_demo_generation_is_idempotent(tmp_path, validate_spec):
    d = ensure_demo(tmp_path / "demo", n_queries=1, query_size=128, surround_size=192, n_candidates=2)
    stamp = {p: p.stat().st_mtime_ns for p in d.rglob("*")}
    again = ensure_demo(tmp_path / "demo", n_queries=1, query_size=128, surround_size=192, n_candidates=2)
    assert again == d and {p: p.stat().st_mtime_ns for p in d.rglob("*")} == stamp
    meta = json.loads((d / "demo.json").read_text())
    want = DemoParams(n_queries=1, query_size=128, surround_size=192, n_candidates=2).to_dict()
    assert {k: meta[k] for k in want} == want and want["version"] == GENERATOR_VERSION
    with pytest.raises(InputError, match="2–10 candidates"):
        DemoParams(n_candidates=1)
    names = {"query": None, "candidates": []}
    (qdir,) = [p for p in d.iterdir() if p.is_dir()]
    for p in qdir.iterdir():
        if p.name.startswith("@"):
            names["query"] = p.name
        elif p.name.startswith("pred_"):
            names["candidates"].append(p.name)
        else:
            assert p.name == "footprint.geojson"
            names["footprint_geojson"] = json.loads(p.read_text())
    validate_spec(names, "astronaut-earthmatch-names")
