"""Crash safety: a real ``geoloc uav`` / ``geoloc astronaut`` process is killed with SIGKILL mid-run, rerun with
``--resume``, and must end with exactly the results of an uninterrupted run: every record once, no torn line.

Each pipeline runs serially and on a 2-worker local Dask cluster (whose worker processes must not
outlive the killed run).
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from run_checks import assert_same_uav_run, lines, strip

GEOLOC = [sys.executable, "-c", "from geoloc.cli.main import main; main()"]


def _group_alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def _kill_after(args: list, log: Path, k: int, timeout_s: float = 240.0, before_kill=None) -> int:
    """Start ``geoloc args`` in its own process group, SIGKILL it once ``log`` holds ≥ k lines (after calling
    ``before_kill(pid)``, when given, while it runs).

    Returns the number of lines at the kill. Waits (bounded) for the whole group — cluster workers
    included — to be gone, killing what is left of the group at the end.
    """
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(
        [*GEOLOC, *map(str, args)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, start_new_session=True
    )
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and proc.poll() is None:
            if log.is_file() and log.read_bytes().count(b"\n") >= k:
                break
            time.sleep(0.01)
        assert proc.poll() is None, f"the run ended before it could be killed: {proc.stderr.read().decode()[-2000:]}"
        if before_kill is not None:
            os.killpg(proc.pid, signal.SIGSTOP)  # paused (workers too), so it is surely alive meanwhile
            before_kill(proc.pid)
        proc.send_signal(signal.SIGKILL)
        if before_kill is not None:
            os.killpg(proc.pid, signal.SIGCONT)  # the workers go on, and see that their run is gone
        proc.wait(30)
        at_kill = log.read_bytes().count(b"\n")
        end = time.monotonic() + 30
        while _group_alive(proc.pid) and time.monotonic() < end:
            time.sleep(0.2)
        orphans = _group_alive(proc.pid)
    finally:
        if _group_alive(proc.pid):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.stderr.close()
    assert not orphans, "worker processes outlived the killed run"
    return at_kill


def _finish(args: list) -> subprocess.CompletedProcess:
    res = subprocess.run(
        [*GEOLOC, *map(str, args), "--resume"],
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert res.returncode == 0, res.stderr[-3000:]
    return res


def _outputs_parse(folder: Path, names) -> None:
    """Whatever exists after the kill is complete: atomic renames leave the old or the new version."""
    for name in names:
        p = folder / name
        if p.exists():
            json.loads(p.read_text(encoding="utf-8"))


# ------------------------------------------------------------------------------------------------- UAV
def _refused(args: list, holder: int) -> None:
    """A second run into the folder of the live run ``holder``: one line naming it, exit 1, JSON on stdout."""
    res = subprocess.run(
        [*GEOLOC, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert res.returncode == 1, res.stderr[-2000:]
    err = res.stderr.strip().splitlines()
    assert len(err) == 2 and err[0].startswith("error: ") and err[1].startswith("hint: "), res.stderr
    assert "another geoloc run is writing this folder" in err[0] and f"pid {holder} on " in err[0]
    assert json.loads(res.stdout)["error"]["type"] == "FolderInUseError"


@pytest.mark.parametrize("second", [False, True], ids=["alone", "second-run-refused"])
@pytest.mark.parametrize("workers", [None, 2], ids=["serial", "dask-2-workers"])
def test_uav_sigkill_then_resume_equals_an_uninterrupted_run(uav_flight, uav_reference, tmp_path, workers, second):
    from geoloc.uav.pipeline import GEOJSON_NAME, LOG_NAME, SUMMARY_NAME

    out = tmp_path / "out"
    args = ["uav", "--aligner", "sift", "--data", uav_flight, "--out", out, "--crop-size", "320", "--device", "cpu"]
    args += ["--format", "json"]
    if workers:
        args += ["--workers", workers]
    log_at_refusal = []

    def second_run(pid: int) -> None:  # into the same folder, without and with --resume: both refused
        before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
        _refused(args, pid)
        _refused([*args, "--resume"], pid)
        log_at_refusal.append(before == {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()})

    at_kill = _kill_after(args, out / LOG_NAME, k=2, before_kill=second_run if second else None)
    if second:
        assert log_at_refusal == [True]  # the refused runs changed nothing in the folder
    done_before = lines(out / LOG_NAME)  # what survived the kill: complete records only
    assert 2 <= len(done_before) == at_kill < 10
    _outputs_parse(out, [GEOJSON_NAME, SUMMARY_NAME])
    resumed = _finish(args)
    assert "taking over the lock of a run that did not end" in resumed.stderr
    assert not (out / ".geoloc.lock").exists()

    records = lines(out / LOG_NAME)

    # Every record written before the kill is kept as written (`smoothed` is the flight's, rewritten once every
    # frame is in, in frame order).
    def own(r: dict) -> dict:
        return {k: v for k, v in strip(r).items() if k != "smoothed"}

    after = {r["key"]: own(r) for r in records}
    assert {r["key"]: after[r["key"]] for r in done_before} == {r["key"]: own(r) for r in done_before}
    assert_same_uav_run(out, uav_reference, 10)


# ------------------------------------------------------------------------------------------- astronaut
@pytest.fixture(scope="module")
def astro(tmp_path_factory):
    """6 generated queries × 3 candidates at 256 px, a protocol file at that size, and an uninterrupted run."""
    from geoloc.astronaut.pipeline import run_astronaut
    from geoloc.astronaut.protocol import load_protocol
    from geoloc.demo.astronaut import generate_demo
    from geoloc.localization.cascade import AlignerChain

    root = tmp_path_factory.mktemp("astro")
    data = generate_demo(root / "data", seed=2, n_queries=6, query_size=256, surround_size=384, n_candidates=3)
    preset = (Path(__file__).resolve().parents[1] / "pipelines" / "earthmatch-aims.toml").read_text()
    assert "image_size = 512" in preset
    proto_file = root / "small.toml"
    proto_file.write_text(preset.replace("image_size = 512", "image_size = 256"))
    proto = load_protocol(proto_file).replace(aligner="sift")  # as `--aligner sift` resolves it
    ref = root / "ref"
    run_astronaut(data, out_dir=ref, protocol=proto, aligner=AlignerChain.from_spec("sift", proto.aligners))
    return data, proto_file, ref


@pytest.mark.parametrize("workers", [None, 2], ids=["serial", "dask-2-workers"])
def test_astronaut_sigkill_then_resume_equals_an_uninterrupted_run(astro, tmp_path, workers):
    data, proto_file, ref = astro
    out = tmp_path / "out"
    args = [
        "astronaut",
        "--queries",
        data,
        "--protocol",
        proto_file,
        "--aligner",
        "sift",
        "--out",
        out,
        "--device",
        "cpu",
        "--format",
        "json",
    ]
    if workers:
        args += ["--workers", workers]
    at_kill = _kill_after(args, out / "queries.jsonl", k=1)
    assert 1 <= at_kill < 6
    _outputs_parse(out, ["footprints.geojson", "summary.json", "run.json"])
    _finish(args)

    for name, key in (("queries.jsonl", ("query_id",)), ("candidates.jsonl", ("query_id", "rank"))):
        records, expected = lines(out / name), lines(ref / name)
        keys = [tuple(r[k] for k in key) for r in records]
        assert len(keys) == len(set(keys)) == len(expected), name
        as_dict = lambda rs, key=key: {tuple(r[k] for k in key): strip(r) for r in rs}  # noqa: E731
        assert as_dict(records) == as_dict(expected), name
    fc, fc_ref = (json.loads((d / "footprints.geojson").read_text()) for d in (out, ref))
    assert fc == fc_ref
    s, s_ref = (json.loads((d / "summary.json").read_text()) for d in (out, ref))
    for summary in (s, s_ref):
        for k in ("seconds_per_query", "aligner_seconds_per_query"):
            summary.pop(k)
    s.pop("dataset"), s_ref.pop("dataset")
    assert s == s_ref
