"""Interrupts held back while a record and its index entry are written: raised after, never between."""

from __future__ import annotations

import json
import os
import signal
import threading

import pytest

from geoloc.run.interrupts import interrupts_held
from geoloc.run.log import RunLog
from geoloc.run.loop import RunOptions, run_job
from tests.run.test_loop import LOGS, _job


@pytest.fixture(autouse=True)
def python_sigint_handler():
    """Python's own SIGINT handler for each test: a process started with SIGINT ignored (a shell's background
    job, nohup) keeps it ignored, and these tests are about the handler a terminal's Ctrl-C meets."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_a_signal_inside_the_block_is_raised_when_the_block_ends():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGINT)
            done.append("after the signal")
    assert done == ["after the signal"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_the_handlers_are_back_and_nothing_is_raised_without_a_signal():
    seen = []

    def handler(signum, frame):
        seen.append(signum)

    old = signal.signal(signal.SIGTERM, handler)
    try:
        with interrupts_held():
            assert signal.getsignal(signal.SIGTERM) is not handler
        assert signal.getsignal(signal.SIGTERM) is handler
        with interrupts_held():
            os.kill(os.getpid(), signal.SIGTERM)
            assert seen == []
        assert seen == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, old)


def test_outside_the_main_thread_the_block_changes_no_handler():
    seen = []

    def worker():
        with interrupts_held():
            seen.append(signal.getsignal(signal.SIGINT))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [signal.default_int_handler]


def test_ctrl_c_right_after_a_record_is_logged_keeps_it_in_the_outputs(tmp_path, monkeypatch):
    append = RunLog.append

    def append_then_interrupt(self, record):
        offset = append(self, record)
        if record["key"] == "k2" and self.path.name == LOGS[0]:
            os.kill(os.getpid(), signal.SIGINT)  # lands before the index knows this record
        return offset

    monkeypatch.setattr(RunLog, "append", append_then_interrupt)
    calls, finished = [], []  # finished: the keys of each outputs' write, the last one on the way out
    with pytest.raises(KeyboardInterrupt):
        run_job(
            _job(range(6), calls, finished),
            out_dir=tmp_path,
            logs=LOGS,
            key_field="key",
            settings={"aligner": "none"},
            options=RunOptions(),
        )
    logged = [json.loads(line)["key"] for line in (tmp_path / LOGS[0]).read_text().splitlines()]
    assert calls == [0, 1, 2] and logged == ["k0", "k1", "k2"]
    assert finished[-1] == logged
