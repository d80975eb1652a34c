"""Real ``geoloc uav`` runs whose output disk fails: full (a small tmpfs), read-only (the tmpfs remounted), not
writable (a folder without write permission). Each gives one line naming the file and the cause, exit 1; the log
stays whole up to its last record, and ``--resume`` once the disk is usable again ends with exactly the
uninterrupted run's outputs.

The tmpfs is mounted in a private user and mount namespace (``unshare -rm``), so these tests need no privilege
beyond what unprivileged user namespaces allow; they are skipped with the reason where that is not allowed.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from run_checks import assert_same_uav_run, lines

GEOLOC = f"{shlex.quote(sys.executable)} -c 'from geoloc.cli.main import main; main()'"
#: The tmpfs: the 10-frame run needs about 300 kB (its GeoPackage alone 160 kB).
TMPFS_KB = 2048


def _can_mount(tmp_path: Path) -> bool:
    if shutil.which("unshare") is None:
        return False
    probe = tmp_path / "probe"
    probe.mkdir()
    res = subprocess.run(
        ["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=64k none {probe}"], capture_output=True
    )
    return res.returncode == 0


@pytest.fixture
def in_tmpfs(tmp_path):
    """``in_tmpfs(script)``: run a shell script in a private mount namespace where ``$MNT`` is a fresh tmpfs of
    ``TMPFS_KB`` kB; what it writes under ``$KEEP`` (outside the tmpfs) stays for the test to read."""
    if not _can_mount(tmp_path):
        pytest.skip("mounting a tmpfs is not allowed here (needs unprivileged user and mount namespaces: unshare -rm)")
    mnt, keep = tmp_path / "mnt", tmp_path / "keep"
    mnt.mkdir()
    keep.mkdir()

    def run(script: str) -> Path:
        full = f"set -u\nmount -t tmpfs -o size={TMPFS_KB}k none \"$MNT\"\n{script}"
        env = {**os.environ, "MNT": str(mnt), "KEEP": str(keep), "OMP_NUM_THREADS": "1"}
        res = subprocess.run(["unshare", "-rm", "sh", "-c", full], env=env, capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
        return keep

    return run


def _uav(flight, *extra) -> str:
    return (
        f"{GEOLOC} uav --aligner sift --data {shlex.quote(str(flight))} --out \"$MNT/out\" --crop-size 320 "
        f"--device cpu --format json {' '.join(extra)}"
    )


def _one_line_failure(keep: Path, name: str, cause: str) -> str:
    """The failed run's stderr is one ``error:`` line naming a file of the run and ``cause``, and a hint; its exit
    code 1; its stdout the JSON error."""
    assert (keep / f"{name}.rc").read_text().strip() == "1"
    err = (keep / f"{name}.err").read_text().strip().splitlines()
    assert len(err) == 2 and err[0].startswith("error: ") and err[1].startswith("hint: "), err
    assert cause in err[0] and "/out/" in err[0], err[0]
    assert json.loads((keep / f"{name}.out").read_text())["ok"] is False
    return err[0]


def _copy(name: str) -> str:
    return f"cp -r \"$MNT/out\" \"$KEEP/{name}\"\n"


def _run(name: str, command: str) -> str:
    return f"{command} > \"$KEEP/{name}.out\" 2> \"$KEEP/{name}.err\"; echo $? > \"$KEEP/{name}.rc\"\n"


@pytest.mark.parametrize("free_kb", [120, 400], ids=["geopackage-first", "later-write"])
def test_a_full_disk_is_one_line_and_resume_after_freeing_space_completes_the_run(
    in_tmpfs, uav_flight, uav_reference, free_kb
):
    keep = in_tmpfs(
        f"head -c {(TMPFS_KB - free_kb) * 1024} /dev/zero > \"$MNT/filler\"\n"
        + _run("full", _uav(uav_flight))
        + _copy("at-failure")
        + "rm \"$MNT/filler\"\n"
        + _run("resumed", _uav(uav_flight, "--resume"))
        + _copy("final")
    )
    line = _one_line_failure(keep, "full", "No space left on device")
    assert "free space on that disk, then rerun with --resume" in (keep / "full.err").read_text()
    records = lines(keep / "at-failure" / "frames.jsonl")  # whole up to its last record
    assert records and len({r["key"] for r in records}) == len(records)
    # The outputs are first written after the first frame: with little room that write fails, so the run stops
    # there; with more, a later write fails (between frames or at the end, as timing decides) and the
    # GeoPackage of the earlier write stays.
    if free_kb < 160:
        assert len(records) == 1 and not (keep / "at-failure" / "uav.gpkg").exists()
    else:
        assert (keep / "at-failure" / "uav.gpkg").stat().st_size > 0
    assert not [p.name for p in (keep / "at-failure").iterdir() if p.name.startswith(".")], line  # no temporaries
    assert (keep / "resumed.rc").read_text().strip() == "0", (keep / "resumed.err").read_text()
    assert_same_uav_run(keep / "final", uav_reference, 10)


def test_a_read_only_disk_is_one_line_and_resume_completes_once_writable(in_tmpfs, uav_flight, uav_reference):
    keep = in_tmpfs(
        _run("first", _uav(uav_flight, "--limit", "3"))
        + "mount -o remount,ro \"$MNT\"\n"
        + _run("readonly", _uav(uav_flight, "--resume"))
        + _copy("at-failure")
        + "mount -o remount,rw \"$MNT\"\n"
        + _run("resumed", _uav(uav_flight, "--resume"))
        + _copy("final")
    )
    assert (keep / "first.rc").read_text().strip() == "0"
    _one_line_failure(keep, "readonly", "Read-only file system")
    assert "read-only" in (keep / "readonly.err").read_text().splitlines()[1]
    assert len(lines(keep / "at-failure" / "frames.jsonl")) == 3
    assert (keep / "resumed.rc").read_text().strip() == "0", (keep / "resumed.err").read_text()
    assert_same_uav_run(keep / "final", uav_reference, 10)


def test_a_folder_without_write_permission_is_one_line(uav_flight, uav_reference, tmp_path):
    """Root writes anywhere: as root the run is started without the capability to override file permissions."""
    prefix = []
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv: cannot drop the permission override")
        prefix = ["setpriv", "--bounding-set=-dac_override,-dac_read_search", "--"]
    out = tmp_path / "out"
    args = [
        *prefix,
        sys.executable,
        "-c",
        "from geoloc.cli.main import main; main()",
        "uav",
        "--aligner",
        "sift",
        "--data",
        str(uav_flight),
        "--out",
        str(out),
        "--crop-size",
        "320",
        "--device",
        "cpu",
        "--format",
        "json",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    assert subprocess.run([*args, "--limit", "3"], capture_output=True, env=env, timeout=300).returncode == 0
    out.chmod(0o555)
    try:
        res = subprocess.run([*args, "--resume"], capture_output=True, text=True, env=env, timeout=300)
    finally:
        out.chmod(0o755)
    assert res.returncode == 1, res.stderr
    err = res.stderr.strip().splitlines()
    assert len(err) == 2 and err[0].startswith(f"error: {out}/") and "Permission denied" in err[0], err
    assert "no permission to write there" in err[1]
    assert json.loads(res.stdout)["error"]["type"] == "PermissionError"
    assert len(lines(out / "frames.jsonl")) == 3
    assert subprocess.run([*args, "--resume"], capture_output=True, env=env, timeout=300).returncode == 0
    assert_same_uav_run(out, uav_reference, 10)
