"""geoloc.run.parallel.ThreadExecutor: items on threads of this process give the records of a serial run, each
thread builds its own aligner once, an item's crash stays that item's, and the compute threads are restored."""

import json
import threading
import time

import pytest

from geoloc.errors import ConfigError, InputError
from geoloc.localization.cascade import AlignerChain, AlignerSpec
from geoloc.run.loop import RunOptions
from geoloc.run.parallel import MAX_AUTO_THREADS, SerialExecutor, ThreadExecutor, open_executor, usable_cores

TIMING = ("seconds", "aligner_s", "timing")


def _strip(records):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in records]


def _whoami(aligner, item):
    time.sleep(0.01)  # long enough for the other thread to take items too
    return threading.get_ident(), id(aligner), aligner.name, item


def _fails_on_odd(aligner, item):
    if item % 2:
        raise InputError(f"item {item} is odd")
    return item * 10


def test_each_thread_builds_its_aligner_once_and_the_first_is_the_one_built_up_front():
    spec = AlignerSpec.of("orb", {}, "cpu")
    with ThreadExecutor(2) as ex:
        first = ex.aligner(spec)
        out = [d.value for d in ex.map(_whoami, range(12), spec)]
    assert sorted(o[3] for o in out) == list(range(12)) and {o[2] for o in out} == {"orb"}
    per_thread: dict[int, set[int]] = {}
    for ident, aligner_id, *_ in out:
        per_thread.setdefault(ident, set()).add(aligner_id)
    assert len(per_thread) == 2 and threading.get_ident() not in per_thread
    assert all(len(ids) == 1 for ids in per_thread.values())  # one aligner per thread, kept for its items
    ids = {next(iter(v)) for v in per_thread.values()}
    assert len(ids) == 2 and id(first) in ids


def test_a_failing_item_yields_its_error_and_the_others_go_on():
    spec = AlignerSpec.of("orb", {}, "cpu")
    with ThreadExecutor(2) as ex:
        done = sorted(ex.map(_fails_on_odd, range(7), spec), key=lambda d: d.index)
    assert [d.value for d in done] == [0, None, 20, None, 40, None, 60]
    assert done[3].error == "InputError: item 3 is odd"


def test_a_built_aligner_is_refused_with_the_way_to_describe_it():
    with ThreadExecutor(2) as ex, pytest.raises(ConfigError, match="recipe") as err:
        list(ex.map(_fails_on_odd, range(2), AlignerChain.from_spec("orb")))
    assert "AlignerSpec.from_aligner" in err.value.hint


def test_a_consumer_that_stops_early_drops_the_rest_and_close_leaves_no_thread():
    spec = AlignerSpec.of("orb", {}, "cpu")
    seen = []

    def note(aligner, item):
        seen.append(item)
        return _whoami(aligner, item)

    with ThreadExecutor(2) as ex:
        it = ex.map(note, range(50), spec)
        next(it)
        it.close()  # what an interrupted run does: the items not started are dropped, those running finish
        assert len(seen) <= 4  # at most the window (2 per thread) ever started
        again = sorted(d.value[3] for d in ex.map(_whoami, range(3), spec))  # the executor still works
        assert again == [0, 1, 2]
    assert not [t for t in threading.enumerate() if t.name.startswith("geoloc-item")]


def test_threads_keep_their_aligners_from_one_map_to_the_next():
    spec = AlignerSpec.of("orb", {}, "cpu")
    with ThreadExecutor(2) as ex:
        a = {d.value[:2] for d in ex.map(_whoami, range(8), spec)}
        b = {d.value[:2] for d in ex.map(_whoami, range(8), spec)}
    assert {ident for _, ident in b} <= {ident for _, ident in a}


def test_compute_threads_are_one_while_open_and_restored_after():
    import cv2

    cv2.setNumThreads(2)
    with ThreadExecutor(2):
        assert cv2.getNumThreads() == 1
    assert cv2.getNumThreads() == 2


def test_open_executor_threads():
    assert isinstance(open_executor(threads=1), SerialExecutor)
    with open_executor(threads=3) as ex:
        assert isinstance(ex, ThreadExecutor) and ex.workers == 3
    n = min(usable_cores(), MAX_AUTO_THREADS)
    with open_executor(threads=None) as ex:
        assert ex.workers == n and isinstance(ex, ThreadExecutor if n > 1 else SerialExecutor)
    with pytest.raises(ConfigError, match="≥ 1"):
        open_executor(threads=0)
    with pytest.raises(ConfigError, match="not both"):
        open_executor(workers=2, threads=2)


def test_uav_on_two_threads_matches_serial(uav_demo, tmp_path):
    from geoloc.config.protocol import resolve_protocol
    from geoloc.uav.pipeline import GEOJSON_NAME, SUMMARY_NAME, run_uav
    from geoloc.uav.protocol import UavProtocol

    settings = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift", "localize.crop_size": 640})
    flight = uav_demo[0]
    serial = run_uav(flight, tmp_path / "serial", settings, options=RunOptions(device="cpu"))
    with ThreadExecutor(2) as ex:
        threaded = run_uav(flight, tmp_path / "threads", settings, options=RunOptions(device="cpu", executor=ex))
    assert len(serial.records) == 4 and {r["status"] for r in serial.records} <= {"localized", "weak"}
    assert _strip(threaded.records) == _strip(serial.records)
    a, b = (json.loads((tmp_path / d / GEOJSON_NAME).read_text()) for d in ("serial", "threads"))
    assert a == b
    sa, sb = (json.loads((tmp_path / d / SUMMARY_NAME).read_text())["regions"] for d in ("serial", "threads"))
    for s in (sa, sb):
        for region in s.values():
            region.pop("fps")  # the only timing-based metric
    assert sa == sb


def test_astronaut_on_two_threads_matches_serial(astronaut_demo, tmp_path):
    from geoloc.astronaut.pipeline import run_astronaut

    data, protocol = astronaut_demo
    sift = AlignerChain.from_spec("sift", protocol.aligners)  # rebuilt per thread from its name and config
    serial = run_astronaut(data, protocol, out_dir=tmp_path / "serial", aligner=sift)
    with ThreadExecutor(2) as ex:
        threaded = run_astronaut(
            data, protocol, out_dir=tmp_path / "threads", aligner=sift, options=RunOptions(executor=ex)
        )
    assert [r["status"] for r in serial.records].count("localized") >= 2
    assert _strip(threaded.records) == _strip(serial.records)
    assert _strip(threaded.related()) == _strip(serial.related())
    name = "footprints.geojson"
    assert (tmp_path / "threads" / name).read_text() == (tmp_path / "serial" / name).read_text()


def test_cli_threads_option(uav_demo, tmp_path, run_cli):
    args = ["uav", "--aligner", "sift", "--data", uav_demo[0], "--crop-size", "320", "--device", "cpu"]
    res = run_cli([*args, "--threads", "2", "--out", tmp_path / "a", "--format", "json", "--limit", "3"])
    assert res.exit_code == 0, res.output
    (region,) = json.loads(res.stdout)["regions"].values()
    assert region["frames"] == 3
    bad = run_cli([*args, "--threads", "2", "--workers", "2", "--out", tmp_path / "b"])
    assert bad.exit_code == 1 and "not both" in bad.output
