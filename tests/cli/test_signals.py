"""A ``geoloc uav`` run stopped by SIGTERM or SIGINT: one line, the outputs written from the frames that finished,
the folder's lock released."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT], ids=["sigterm", "sigint"])
def test_a_stopped_run_says_so_writes_what_finished_and_releases_the_folder(uav_flight, tmp_path, signum):
    out = tmp_path / "out"
    args = ["uav", "--aligner", "sift", "--data", uav_flight, "--out", out, "--crop-size", "320", "--device", "cpu"]
    proc = subprocess.Popen(
        [sys.executable, "-c", "from geoloc.cli.main import main; main()", *map(str, args), "--format", "json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        # A shell without job control starts background commands with SIGINT ignored, and Python then keeps
        # ignoring it: the run under test gets the default disposition whatever started this test.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    log = out / "frames.jsonl"
    deadline = time.monotonic() + 240
    while not (log.exists() and log.read_bytes().count(b"\n") >= 2) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        time.sleep(0.05)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signum, stderr.decode()[-2000:]
    err = stderr.decode().strip().splitlines()
    assert err[-2] == (
        f"error: interrupted ({signal.Signals(signum).name}): the items that finished are kept, the outputs "
        "written from them"
    )
    assert err[-1] == "hint: rerun with --resume to continue"
    assert json.loads(stdout)["ok"] is False
    assert not (out / ".geoloc.lock").exists()
    logged = [json.loads(line)["key"] for line in log.read_text().splitlines()]
    summary = json.loads((out / "summary.json").read_text())
    assert sum(r["frames"] for r in summary["regions"].values()) == len(logged) < 10
    features = json.loads((out / "uav.geojson").read_text())["features"]
    placed = {json.loads(line)["key"] for line in log.read_text().splitlines() if json.loads(line).get("centre")}
    assert placed <= {f["properties"].get("key") for f in features} - {None} <= set(logged)
