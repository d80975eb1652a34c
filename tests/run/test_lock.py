"""The output-folder lock between real processes: a live holder refuses a second run and is named, a killed
holder's lock is taken over, a run that ends frees the folder."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys

import pytest

from geoloc.errors import FolderInUseError
from geoloc.run.lock import LOCK_NAME, hold_folder

HOLD = """
import sys, time
from geoloc.run.lock import hold_folder
with hold_folder(sys.argv[1]):
    print("held", flush=True)
    time.sleep(60)
"""


def _holder(folder):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_a_live_holder_refuses_a_second_run_naming_pid_host_and_start(tmp_path):
    proc = _holder(tmp_path)
    try:
        with pytest.raises(FolderInUseError) as info:
            with hold_folder(tmp_path):
                pass
        assert info.value.path == str(tmp_path)
        message = info.value.message
        assert f"pid {proc.pid} on {socket.gethostname()}, started 20" in message
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == proc.pid
    finally:
        proc.kill()
        proc.wait()


def test_a_killed_holders_lock_is_taken_over_with_one_warning(tmp_path):
    proc = _holder(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (tmp_path / LOCK_NAME).is_file()  # left behind, but no process holds it any more
    warnings = []
    with hold_folder(tmp_path, warnings.append):
        assert json.loads((tmp_path / LOCK_NAME).read_text())["pid"] == os.getpid()
    assert len(warnings) == 1 and f"pid {proc.pid}" in warnings[0] and "did not end" in warnings[0]
    assert not (tmp_path / LOCK_NAME).exists()  # a run that ends removes its lock


def test_holding_is_reentrant_in_one_process_and_the_folder_is_free_after(tmp_path):
    with hold_folder(tmp_path):
        with hold_folder(tmp_path / "."):
            assert (tmp_path / LOCK_NAME).is_file()
        assert (tmp_path / LOCK_NAME).is_file()
    assert not (tmp_path / LOCK_NAME).exists()
    proc = _holder(tmp_path)  # another process can take it now
    proc.kill()
    proc.wait()


def test_a_waiting_run_never_shares_the_folder_with_the_next_holder(tmp_path):
    """Many processes race for the folder, each holding it briefly: at no time do two hold it."""
    race = """
import os, sys, time
from geoloc.errors import FolderInUseError
from geoloc.run.lock import hold_folder
folder, marks, end = sys.argv[1], sys.argv[2], time.monotonic() + 3
while time.monotonic() < end:
    try:
        with hold_folder(folder):
            fd = os.open(marks, os.O_WRONLY | os.O_APPEND)
            os.write(fd, b"+"); time.sleep(0.002); os.write(fd, b"-")
            os.close(fd)
    except FolderInUseError:
        pass
"""
    marks = tmp_path / "marks"
    marks.write_bytes(b"")
    procs = [subprocess.Popen([sys.executable, "-c", race, str(tmp_path / "out"), str(marks)]) for _ in range(4)]
    for p in procs:
        assert p.wait(60) == 0
    seq = marks.read_bytes()
    assert len(seq) > 20 and seq == b"+-" * (len(seq) // 2)  # strictly alternating: one holder at a time


def test_a_file_system_without_locks_runs_unprotected_and_says_so(tmp_path, monkeypatch):
    import errno
    import fcntl

    def no_locks(fd, op):
        raise OSError(errno.ENOLCK, os.strerror(errno.ENOLCK))

    monkeypatch.setattr(fcntl, "flock", no_locks)
    warnings = []
    with hold_folder(tmp_path, warnings.append):
        pass
    assert len(warnings) == 1 and "cannot lock the folder" in warnings[0] and "would not be refused" in warnings[0]
