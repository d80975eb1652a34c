"""The shared options of the pipeline commands become one RunOptions, handed whole to the pipeline's run."""

from __future__ import annotations

import pytest
import typer

from geoloc.cli.common import run_options
from geoloc.errors import InputError
from geoloc.run.loop import RunOptions
from geoloc.run.parallel import SerialExecutor, ThreadExecutor


def test_run_options_are_built_from_the_shared_options(tmp_path):
    def progress(key, status):
        return None

    with SerialExecutor() as ex:
        options = run_options(tmp_path, "cpu", True, 2, True, True, executor=ex, progress=progress)
    assert options == RunOptions(
        resume=True,
        limit=2,
        skip_bad=True,
        device="cpu",
        plot_dir=tmp_path / "plots",
        progress=progress,
        executor=ex,
    )
    assert run_options(tmp_path, "auto", False, None, False, False) == RunOptions()
    with pytest.raises(typer.BadParameter, match="give --out too"):
        run_options(None, "auto", False, None, True, False)


def _stop(seen):
    def run(*args, options, **kw):
        seen.append(options)
        raise InputError("stopped by the test")

    return run


def _check(options: RunOptions, out) -> None:
    assert (options.resume, options.limit, options.skip_bad, options.device) == (True, 2, True, "cpu")
    assert options.plot_dir == out / "plots" and callable(options.progress)
    assert isinstance(options.executor, ThreadExecutor) and options.executor.workers == 2


def test_the_uav_command_hands_its_options_to_the_run(run_cli, uav_flight, tmp_path, monkeypatch):
    import geoloc.cli.uav

    seen = []
    monkeypatch.setattr(geoloc.cli.uav, "run_uav", _stop(seen))
    out = tmp_path / "out"
    args = ["uav", "--data", uav_flight, "--out", out, "--device", "cpu", "--limit", "2", "--threads", "2"]
    res = run_cli([*args, "--resume", "--skip-bad-records", "--plot", "--no-report"])
    assert res.exit_code == 1 and "stopped by the test" in res.stderr
    (options,) = seen
    _check(options, out)


def test_the_astronaut_command_hands_its_options_to_the_run(run_cli, astronaut_demo, tmp_path, monkeypatch):
    import geoloc.cli.astronaut

    seen = []
    monkeypatch.setattr(geoloc.cli.astronaut, "run_astronaut", _stop(seen))
    out = tmp_path / "out"
    args = ["astronaut", "--queries", astronaut_demo[0], "--out", out, "--device", "cpu", "--limit", "2"]
    res = run_cli([*args, "--threads", "2", "--resume", "--skip-bad-records", "--plot", "--no-report"])
    assert res.exit_code == 1 and "stopped by the test" in res.stderr
    (options,) = seen
    _check(options, out)
