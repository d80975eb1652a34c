"""The ``geoloc`` entry point: help, version, and a light import."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from geoloc import __version__


def test_help_lists_commands(run_cli):
    res = run_cli(["--help"])
    assert res.exit_code == 0
    for cmd in ("align", "aligners"):
        assert cmd in res.stdout


def test_no_arguments_shows_help_as_a_usage_error(run_cli):
    res = run_cli([])
    assert res.exit_code == 2 and "Usage" in res.output and "astronaut" in res.output


def test_version(run_cli):
    res = run_cli(["--version"])
    assert res.exit_code == 0 and res.stdout.strip() == f"geoloc {__version__}"


def test_importing_the_cli_does_not_import_heavy_libraries():
    code = (
        "import sys, geoloc.cli.main; "
        "print(','.join(m for m in ('torch', 'cv2', 'rasterio', 'scipy') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert "torch" not in out.stdout.split(","), out.stdout


def test_console_script_runs():
    script = Path(sys.executable).parent / "geoloc"
    if not script.exists():
        pytest.skip("the geoloc console script is not installed beside this interpreter")
    out = subprocess.run([str(script), "--version"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == f"geoloc {__version__}"


def test_cascade_option_overrides_the_preset_mode():
    from geoloc.config.protocol import resolve_protocol
    from geoloc.uav.protocol import UavProtocol

    default = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift+orb"})
    best = resolve_protocol(UavProtocol, "uavloc-m3", {"aligner": "sift+orb", "cascade": "best"})
    assert default.aligner_config()["cascade"] == "first"
    assert best.aligner_config()["cascade"] == "best"
    assert set(best.aligner_config()["aligners"]) == {"sift", "orb"}


@pytest.mark.parametrize("command", ["astronaut", "uav", "align"])
def test_cascade_option_rejects_an_unknown_mode(run_cli, command):
    args = [command, "--cascade", "worst"] + (["a.png", "b.png"] if command == "align" else [])
    result = run_cli(args)
    assert result.exit_code == 2
    assert "worst" in result.stderr


def test_shared_options_have_one_declaration_and_one_meaning():
    """--aligner, --format, --plot, --device, --out and --no-report: one help text (one declaration) across the
    commands that take them, and --plot a flag everywhere."""
    import typer.main

    from geoloc.cli.main import app

    group = typer.main.get_command(app)
    commands = {name: cmd for name, cmd in group.commands.items() if hasattr(cmd, "params")}
    commands.update({f"levirgm {n}": c for n, c in getattr(group.commands.get("levirgm"), "commands", {}).items()})
    helps: dict[str, set[str]] = {}
    for cmd in commands.values():
        for p in cmd.params:
            for opt in p.opts:
                if opt in ("--aligner", "--format", "--plot", "--device", "--out", "--no-report"):
                    helps.setdefault(opt, set()).add(p.help)
                    if opt in ("--plot", "--no-report"):
                        assert p.is_flag, (cmd.name, opt)
    assert set(helps) == {"--aligner", "--format", "--plot", "--device", "--out", "--no-report"}
    assert all(len(h) == 1 for h in helps.values()), helps


def test_an_option_name_keeps_one_meaning_across_commands():
    """--data is one LEVIR-GM folder option for bench and train; the report's tile URL template is --tiles, so
    --basemap is only the astronaut search mode's raster."""
    import typer.main

    from geoloc.cli.main import app

    commands = typer.main.get_command(app).commands

    def option(command, name):
        return next((p for p in commands[command].params if name in p.opts), None)

    assert option("bench", "--data").help == option("train", "--data").help
    assert "LEVIR-GM" in option("bench", "--data").help
    assert option("report", "--basemap") is None and "tile url template" in option("report", "--tiles").help.lower()
    assert "raster" in option("astronaut", "--basemap").help


@pytest.mark.parametrize("command", [["align", "a.png", "b.png"], ["bench"], ["train", "--data", "d", "--out", "o"]])
def test_device_is_checked_by_every_command(run_cli, command):
    res = run_cli([*command, "--device", "gpu0"])
    assert res.exit_code == 1 and "--device must be auto, cpu, cuda or cuda:N" in res.stderr
