"""Benchmark reports: a rich table (methods × PCK, AUC, ms), robustness tables, a PCK-curve PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from geoloc.run.atomicio import atomic_path

#: Method colours (RGB), shared with the HTML report's chart.
COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]  # RGB


def _f(v: float, digits: int = 1) -> str:
    return "–" if v is None or not np.isfinite(v) else f"{v:.{digits}f}"


def main_table(summary: dict, title: str = "LEVIR-GM dense registration"):
    from rich.table import Table

    t = Table(title=title)
    t.add_column("Method", style="bold")
    for th in summary["thresholds"]:
        t.add_column(f"PCK@{th:g}", justify="right")
    t.add_column("AUC", justify="right", style="bold")
    t.add_column("ms", justify="right")
    t.add_column("failed", justify="right")
    for name, m in summary["methods"].items():
        t.add_row(name, *[_f(v) for v in m["pck"].values()], _f(m["auc"]), _f(m["ms"]), f"{m['failed']}/{m['pairs']}")
    return t


def breakdown_tables(summary: dict) -> list:
    from rich.table import Table

    tables = []
    methods = list(summary["methods"])
    for b in summary["breakdown"].values():
        t = Table(title=f"AUC / PCK@3 by {b['label']}")
        t.add_column("bin")
        t.add_column("n", justify="right")
        for m in methods:
            t.add_column(m, justify="right")
        for entry in b["bins"]:
            n = max((v["n"] for v in entry["methods"].values()), default=0)
            t.add_row(
                entry["label"],
                str(n),
                *[f"{_f(entry['methods'][m]['auc'])} / {_f(entry['methods'][m]['pck3'])}" for m in methods],
            )
        tables.append(t)
    if summary.get("by_source"):
        t = Table(title="AUC / PCK@3 by source")
        t.add_column("source")
        t.add_column("n", justify="right")
        for m in methods:
            t.add_column(m, justify="right")
        for src, per in summary["by_source"].items():
            n = max((v["n"] for v in per.values()), default=0)
            t.add_row(src, str(n), *[f"{_f(per[m]['auc'])} / {_f(per[m]['pck3'])}" for m in methods])
        tables.append(t)
    return tables


def markdown_table(summary: dict) -> str:
    th = summary["thresholds"]
    head = "| Method | " + " | ".join(f"PCK@{t:g}" for t in th) + " | AUC | ms | failed |"
    rows = [head, "|" + "---|" * (len(th) + 4)]
    for name, m in summary["methods"].items():
        rows.append(
            f"| {name} | "
            + " | ".join(_f(v) for v in m["pck"].values())
            + f" | {_f(m['auc'])} | {_f(m['ms'])} | {m['failed']}/{m['pairs']} |"
        )
    return "\n".join(rows) + "\n"


def plot_pck(summary: dict, path, width: int = 900, height: int = 560) -> Path:
    """Mean PCK (%) against the threshold (px) per method, drawn with OpenCV (no matplotlib needed)."""
    import cv2

    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 70, 200, 40, 60
    pw, ph = width - left - right, height - top - bottom
    xs = np.asarray(summary["curve_thresholds"], float)
    xmax = float(xs.max()) if xs.size else 10.0

    def px(x, y):
        return int(round(left + x / xmax * pw)), int(round(top + (1 - y / 100.0) * ph))

    font = cv2.FONT_HERSHEY_SIMPLEX
    for gx in range(0, int(xmax) + 1):
        cv2.line(img, px(gx, 0), px(gx, 100), (225, 225, 225), 1)
        cv2.putText(img, str(gx), (px(gx, 0)[0] - 5, top + ph + 20), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for gy in range(0, 101, 20):
        cv2.line(img, px(0, gy), px(xmax, gy), (225, 225, 225), 1)
        cv2.putText(img, str(gy), (left - 35, px(0, gy)[1] + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.rectangle(img, px(0, 100), px(xmax, 0), (0, 0, 0), 1)
    cv2.putText(img, "threshold (px)", (left + pw // 2 - 50, height - 15), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, "PCK (%)", (10, top - 15), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    for i, (name, m) in enumerate(summary["methods"].items()):
        if not m["curve"]:
            continue
        r, g, b = COLORS[i % len(COLORS)]
        pts = np.array([px(x, y) for x, y in zip(xs, m["curve"])], np.int32)
        cv2.polylines(img, [pts], False, (b, g, r), 2, cv2.LINE_AA)
        ly = top + 20 + 24 * i
        cv2.line(img, (left + pw + 15, ly), (left + pw + 40, ly), (b, g, r), 2, cv2.LINE_AA)
        cv2.putText(img, f"{name} ({_f(m['auc'])})", (left + pw + 46, ly + 5), font, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, path.suffix) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"cannot write {path}")
    return path
