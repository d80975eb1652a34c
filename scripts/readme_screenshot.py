"""The README's report screenshot: the UAV demo's report.html (``make demo``) opened in headless Chromium.

python scripts/readme_screenshot.py [--run out/uav] [--png docs/report.png]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from geoloc.report.browser import Browser
from geoloc.report.page import REPORT_FILE


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("out/uav"))
    ap.add_argument("--png", type=Path, default=Path("docs/report.png"))
    args = ap.parse_args()
    with Browser(1100, 700) as browser:
        browser.open(args.run / REPORT_FILE)
        browser.wait_for("window.geolocReport && geolocReport.ready")
        browser.evaluate("new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(true))))")
        args.png.parent.mkdir(parents=True, exist_ok=True)
        args.png.write_bytes(browser.screenshot())
    print(args.png)


if __name__ == "__main__":
    main()
