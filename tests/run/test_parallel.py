"""geoloc.run.parallel: serial and Dask executors give the same results; one aligner per worker; per-item errors.

One 2-worker local cluster serves the whole module (this machine has 2 shared cores): the UAV
pipeline on a generated 4-frame flight must give the same records, GeoJSON and metrics as serially.
"""

import json
import os
import sys

import pytest

from geoloc.errors import ConfigError, InputError, UnknownNameError
from geoloc.localization.cascade import AlignerChain, AlignerSpec
from geoloc.run.loop import RunOptions
from geoloc.run.parallel import DaskExecutor, SerialExecutor, open_executor

TIMING = ("seconds", "timing")

pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)

# The test functions below run on the workers: ship them by value, whatever sys.path the workers have.
cloudpickle.register_pickle_by_value(sys.modules[__name__])


def _strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


@pytest.fixture(scope="module")
def cluster():
    with open_executor(workers=2, timeout_s=120) as ex:
        assert isinstance(ex, DaskExecutor) and ex.workers == 2
        yield ex
    # closed: no worker process of this cluster is left
    assert ex.client.status == "closed" and ex.cluster.status.name == "closed"


@pytest.fixture(scope="module")
def flight(uav_demo):
    return uav_demo[0]


@pytest.fixture(scope="module")
def settings():
    from geoloc.config.protocol import resolve_protocol
    from geoloc.uav.protocol import UavProtocol

    return resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift", "localize.crop_size": 640})


def _whoami(aligner, item, tag):
    return os.getpid(), id(aligner), aligner.name, item, tag


def _fails_on_odd(aligner, item):
    if item % 2:
        raise InputError(f"item {item} is odd")
    return item * 10


def test_uav_on_two_workers_matches_serial(cluster, flight, settings, tmp_path):
    from geoloc.uav.pipeline import GEOJSON_NAME, LOG_NAME, SUMMARY_NAME, run_uav

    serial = run_uav(flight, tmp_path / "serial", settings, options=RunOptions(device="cpu"))
    dask = run_uav(flight, tmp_path / "dask", settings, options=RunOptions(device="cpu", executor=cluster))
    assert len(serial.records) == 4 and {r["status"] for r in serial.records} <= {"localized", "weak"}
    assert _strip(dask.records) == _strip(serial.records)
    a, b = (json.loads((tmp_path / d / GEOJSON_NAME).read_text()) for d in ("serial", "dask"))
    assert a == b and len(a["features"]) > 4
    sa, sb = (json.loads((tmp_path / d / SUMMARY_NAME).read_text())["regions"] for d in ("serial", "dask"))
    for s in (sa, sb):
        for region in s.values():
            region.pop("fps")  # the only timing-based metric
    assert sa == sb
    # the log holds each frame once, complete, in whatever order the workers finished
    lines = [json.loads(line) for line in (tmp_path / "dask" / LOG_NAME).read_text().splitlines()]
    assert sorted(r["key"] for r in lines) == sorted(r["key"] for r in serial.records)


def test_each_worker_builds_its_aligner_once(cluster):
    spec = AlignerSpec.of("orb", {}, "cpu")
    out = [d.value for d in cluster.map(_whoami, range(8), spec, "t")]
    assert sorted(o[3] for o in out) == list(range(8))
    assert {o[2] for o in out} == {"orb"} and {o[4] for o in out} == {"t"}
    per_pid = {}
    for pid, ident, *_ in out:
        per_pid.setdefault(pid, set()).add(ident)
    assert os.getpid() not in per_pid and 1 <= len(per_pid) <= 2
    assert all(len(ids) == 1 for ids in per_pid.values())  # the same aligner object for every item of a worker
    again = {d.value[:2] for d in cluster.map(_whoami, range(4), spec, "t")}
    assert all(ident in per_pid[pid] for pid, ident in again)  # kept between runs


def test_a_failing_item_yields_its_error_and_the_others_go_on(cluster):
    spec = AlignerSpec.of("orb", {}, "cpu")
    for ex in (SerialExecutor(), cluster):
        done = sorted(ex.map(_fails_on_odd, range(6), spec), key=lambda d: d.index)
        assert [d.value for d in done] == [0, None, 20, None, 40, None]
        assert [d.error for d in done][1] == "InputError: item 1 is odd"


def test_cheap_items_travel_in_batches_each_with_its_own_result(cluster):
    """2,000 items of microseconds: batched into few Dask tasks, every item yields once, errors stay per item."""
    done = sorted(cluster.map(_fails_on_odd, range(2000), AlignerSpec.of("orb", {}, "cpu")), key=lambda d: d.index)
    assert [d.index for d in done] == list(range(2000))
    assert all(d.value == 10 * d.index and d.error is None for d in done[::2])
    assert all(d.value is None and d.error == f"InputError: item {d.index} is odd" for d in done[1::2])


def test_joining_an_existing_cluster_by_address(cluster):
    address = cluster.cluster.scheduler_address
    with open_executor(scheduler=address) as ex:
        assert ex.cluster is None and ex.workers == 2
        got = sorted(d.value for d in ex.map(_fails_on_odd, [0, 2, 4], AlignerSpec.of("orb")))
    assert got == [0, 20, 40]
    assert cluster.client.status == "running"  # leaving the joined cluster does not stop it


def test_cli_scheduler_option(cluster, flight, tmp_path, run_cli):
    args = ["uav", "--aligner", "sift", "--data", flight, "--crop-size", "320", "--device", "cpu", "--limit", "2"]
    res = run_cli([*args, "--scheduler", cluster.cluster.scheduler_address, "--out", tmp_path, "--format", "json"])
    assert res.exit_code == 0, res.output
    (region,) = json.loads(res.stdout)["regions"].values()
    assert region["frames"] == 2
    bad = run_cli(["uav", "--data", flight, "--scheduler", "tcp://x:1", "--workers", "2", "--out", tmp_path / "b"])
    assert bad.exit_code == 1 and "not both" in bad.output


def test_unknown_aligner_fails_before_any_frame(cluster, flight, settings, tmp_path):
    import dataclasses

    from geoloc.uav.pipeline import LOG_NAME, run_uav

    with pytest.raises(UnknownNameError, match="no-such-aligner"):
        run_uav(
            flight,
            tmp_path,
            dataclasses.replace(settings, aligner="no-such-aligner"),
            options=RunOptions(device="cpu", executor=cluster),
        )
    assert (tmp_path / LOG_NAME).read_text() == ""


def test_open_executor_arguments():
    assert isinstance(open_executor(), SerialExecutor)
    with pytest.raises(ConfigError, match="not both"):
        open_executor(workers=2, scheduler="tcp://127.0.0.1:8786")
    with pytest.raises(ConfigError, match="≥ 1"):
        open_executor(workers=0)
    with pytest.raises(ConfigError, match="cannot reach the Dask scheduler"):
        open_executor(scheduler="tcp://127.0.0.1:9", timeout_s=3)


def test_astronaut_on_two_workers_matches_serial(cluster, astronaut_demo, tmp_path):
    from geoloc.astronaut.pipeline import run_astronaut

    data, protocol = astronaut_demo
    sift = AlignerChain.from_spec("sift", protocol.aligners)  # on Dask, rebuilt on each worker from its name and config
    runs = {
        name: run_astronaut(
            data,
            out_dir=tmp_path / name,
            protocol=protocol,
            aligner=sift,
            options=RunOptions(plot_dir=tmp_path / name / "plots", executor=ex),
        )
        for name, ex in (("serial", None), ("dask", cluster))
    }
    serial, dask = runs["serial"], runs["dask"]
    assert [r["status"] for r in serial.records].count("localized") >= 2
    strip = lambda rs: [{k: v for k, v in r.items() if k not in ("seconds", "aligner_s")} for r in rs]  # noqa: E731
    assert strip(dask.records) == strip(serial.records) and strip(dask.related()) == strip(serial.related())
    for name in ("footprints.geojson",):
        assert (tmp_path / "dask" / name).read_text() == (tmp_path / "serial" / name).read_text()
    sa, sb = (json.loads((tmp_path / d / "summary.json").read_text()) for d in ("serial", "dask"))
    for s in (sa, sb):
        s.pop("seconds_per_query"), s.pop("aligner_seconds_per_query")
    assert sa == sb
    assert sorted(p.name for p in (tmp_path / "dask" / "plots").iterdir()) == sorted(
        p.name for p in (tmp_path / "serial" / "plots").iterdir()
    )


def _dies_on_one(aligner, item):
    if item == 1:
        os._exit(3)  # the worker process dies mid-task (a segfaulting aligner would look the same)
    return item


def test_a_dead_worker_fails_its_item_only(cluster):
    """Runs last: the cluster loses (and its nanny restarts) a worker."""
    scheduler = cluster.cluster.scheduler
    allowed, scheduler.allowed_failures = scheduler.allowed_failures, 0  # no retry on another worker
    try:
        done = sorted(cluster.map(_dies_on_one, range(3), AlignerSpec.of("orb")), key=lambda d: d.index)
    finally:
        scheduler.allowed_failures = allowed
    assert [d.index for d in done] == [0, 1, 2]
    assert done[1].value is None and done[1].error.startswith("KilledWorker")
    for d in (done[0], done[2]):  # a task queued on the dying worker may share its fate; none is lost
        assert d.value == d.index or d.error.startswith("KilledWorker")
    cluster.client.wait_for_workers(2, timeout=120)
