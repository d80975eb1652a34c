"""The README's report screenshot: a UAV demo run's report.html, with its photos draped on the map, opened in
headless Chromium. Without the run folder the demo flight is generated and run first, with the preset's default
aligner on the CPU.

python scripts/readme_screenshot.py [--run out/uav] [--png docs/report.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from geoloc.report.browser import Browser
from geoloc.report.page import write_report
from geoloc.run.atomicio import atomic_write_bytes


def _run_demo(out: Path) -> None:
    from geoloc.config.protocol import resolve_protocol
    from geoloc.demo.uav import ensure_demo
    from geoloc.uav.pipeline import run_uav
    from geoloc.uav.protocol import UavProtocol

    run_uav(ensure_demo(), out, resolve_protocol(UavProtocol, "uavloc-m3"), device="cpu")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("out/uav"))
    ap.add_argument("--png", type=Path, default=Path("docs/report.png"))
    args = ap.parse_args()
    if not (args.run / "frames.jsonl").is_file():
        _run_demo(args.run)
    report = write_report(args.run)  # this version's page, whatever wrote the run
    with Browser(1100, 700) as browser:
        browser.open(report)
        browser.wait_for("window.geolocReport && geolocReport.ready")
        browser.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")
        args.png.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(args.png, browser.screenshot())
    print(args.png)


if __name__ == "__main__":
    main()
