"""`geoloc train` on a small LEVIR-GM-format folder: both stages, summary JSON, best.pt loads, resume, errors."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from geoloc.cli.main import app
from geoloc.models.loretta.checkpoint import load_checkpoint

from .test_trainer import _pair


def _write_split(root, split: str, n: int, size: int = 128) -> None:
    folder = root / split
    folder.mkdir(parents=True)
    lines = []
    for i in range(n):
        s = _pair(size, 10 * i + len(split), angle=0.1 * i)
        sid = f"{split}_{i:05d}"
        for key, name in (("ref", "ref"), ("sensed", "sen")):
            img = (s[key][0].numpy() * 255).round().astype(np.uint8)
            cv2.imwrite(str(folder / f"{sid}_{name}.png"), img)
        np.savez(
            folder / f"{sid}.npz",
            warp=s["warp"].numpy(),
            matchability=s["matchability"].numpy().astype(np.uint8),
            affine=s["affine"].numpy(),
        )
        lines.append(json.dumps({"id": sid, "ref": f"{sid}_ref.png", "sen": f"{sid}_sen.png", "targets": f"{sid}.npz"}))
    (folder / "pairs.jsonl").write_text("\n".join(lines) + "\n")


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("lv")
    _write_split(root, "train", 3)
    _write_split(root, "val", 1)
    return root


def _args(data, out, *extra):
    return [
        "train",
        "--data",
        str(data),
        "--out",
        str(out),
        "--steps",
        "2",
        "--set",
        "crop=64",
        "--set",
        "batch_1=2",
        "--set",
        "batch_2=1",
        "--set",
        "val_pairs=1",
        "--set",
        "threads=null",
        "--set",
        "warmup_steps=0",
        "-q",
        *extra,
    ]


def test_train_cli_runs_both_stages_and_resumes(tiny_data, tmp_path):
    out = tmp_path / "run"
    res = CliRunner().invoke(app, _args(tiny_data, out))
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    assert set(summary["stages"]) == {"1", "2"} and summary["stages"]["1"]["steps"] == 2
    model = load_checkpoint(out / "best.pt")
    assert model.config.backbone == "xfeat" and model.config.quarter_turns  # the loretta-s preset
    cfg = json.loads((out / "train_config.json").read_text())
    assert cfg["steps_1"] == cfg["steps_2"] == 2 and cfg["crop"] == 64 and cfg["weight_decay"] == 0.1
    # resuming a finished run trains nothing more and keeps the result
    again = CliRunner().invoke(app, _args(tiny_data, out, "--resume"))
    assert again.exit_code == 0, again.output
    assert json.loads(again.stdout)["best_val_auc"] == pytest.approx(summary["best_val_auc"])
    # a state given by path continues into another folder
    moved = CliRunner().invoke(app, _args(tiny_data, tmp_path / "moved", "--resume-from", str(out / "last.pt")))
    assert moved.exit_code == 0, moved.output
    assert json.loads(moved.stdout)["best_val_auc"] == pytest.approx(summary["best_val_auc"])
    assert (tmp_path / "moved" / "best.pt").is_file()


def test_train_cli_errors_are_one_line(tiny_data, tmp_path):
    res = CliRunner().invoke(app, _args(tiny_data, tmp_path / "a", "--stage", "3"))
    assert res.exit_code == 1 and "--stage must be 1, 2 or both" in res.output
    res = CliRunner().invoke(app, _args(tiny_data, tmp_path / "b", "--stage", "2"))
    assert res.exit_code == 1 and "needs a trained localization branch" in res.output
    res = CliRunner().invoke(app, _args(tiny_data, tmp_path / "c", "--set", "bogus=1"))
    assert res.exit_code == 1 and "bogus" in res.output
    res = CliRunner().invoke(app, _args(tiny_data, tmp_path / "e", "--resume-from", str(tmp_path / "none.pt")))
    assert res.exit_code == 1 and "no such training state" in res.output
    res = CliRunner().invoke(app, _args(tmp_path / "nodata", tmp_path / "d"))
    assert res.exit_code == 1 and "pairs.jsonl" in res.output
