"""The bench's PCK curves as an inline SVG chart: mean PCK (%) against the threshold (px), one polyline per
method, the same colours and legend (method and AUC) as :func:`geoloc.evaluation.report.plot_pck`."""

from __future__ import annotations

from html import escape

from geoloc.evaluation.report import COLORS

WIDTH, HEIGHT = 720, 420
LEFT, RIGHT, TOP, BOTTOM = 56, 190, 20, 48


def pck_svg(pck: dict) -> str:
    """``pck``: ``{"thresholds": [px…], "methods": {name: {"curve": [PCK %…], "auc": float}}}``."""
    xs = [float(x) for x in pck["thresholds"]]
    xmax = max(xs) if xs else 10.0
    pw, ph = WIDTH - LEFT - RIGHT, HEIGHT - TOP - BOTTOM

    def px(x: float, y: float) -> str:
        return f"{LEFT + x / xmax * pw:.1f},{TOP + (1 - y / 100.0) * ph:.1f}"

    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" class="pck-chart" viewBox="0 0 {WIDTH} {HEIGHT}" '
        f'width="{WIDTH}" height="{HEIGHT}" role="img" aria-label="PCK curves">',
        '<g stroke="#ddd" stroke-width="1">',
    ]
    for gx in range(0, int(xmax) + 1):
        parts.append(f'<polyline points="{px(gx, 0)} {px(gx, 100)}"/>')
    for gy in range(0, 101, 20):
        parts.append(f'<polyline points="{px(0, gy)} {px(xmax, gy)}"/>')
    parts.append('</g><g font-size="12" font-family="sans-serif" fill="#000">')
    for gx in range(0, int(xmax) + 1):
        x, y = px(gx, 0).split(",")
        parts.append(f'<text x="{x}" y="{float(y) + 16:.1f}" text-anchor="middle">{gx}</text>')
    for gy in range(0, 101, 20):
        x, y = px(0, gy).split(",")
        parts.append(f'<text x="{float(x) - 6:.1f}" y="{float(y) + 4:.1f}" text-anchor="end">{gy}</text>')
    parts.append(
        f'<text x="{LEFT + pw / 2:.1f}" y="{HEIGHT - 8}" text-anchor="middle">threshold (px)</text>'
        f'<text x="8" y="{TOP - 6}">PCK (%)</text></g>'
        f'<rect x="{LEFT}" y="{TOP}" width="{pw}" height="{ph}" fill="none" stroke="#000"/>'
    )
    for i, (name, m) in enumerate(pck["methods"].items()):
        r, g, b = COLORS[i % len(COLORS)]
        colour = f"rgb({r},{g},{b})"
        label = escape(f"{name} ({'–' if m['auc'] is None else format(m['auc'], '.1f')})")
        if m["curve"]:
            points = " ".join(px(x, y) for x, y in zip(xs, m["curve"]))
            parts.append(
                f'<polyline class="pck-curve" data-method="{escape(name)}" points="{points}" fill="none" '
                f'stroke="{colour}" stroke-width="2"/>'
            )
        ly = TOP + 14 + 20 * i
        parts.append(
            f'<polyline points="{LEFT + pw + 12},{ly} {LEFT + pw + 36},{ly}" stroke="{colour}" '
            f'stroke-width="2"/><text x="{LEFT + pw + 42}" y="{ly + 4}" font-size="12" '
            f'font-family="sans-serif">{label}</text>'
        )
    parts.append("</svg>")
    return "".join(parts)


def risk_coverage_svg(rc: dict, width: int = 360, height: int = 260) -> str:
    """``rc``: ``{"coverage": [fraction accepted…], "risk": [error rate among them…], "n": items}`` (items by
    decreasing ``p_correct``) as a step line, both axes 0–1."""
    left, right, top, bottom = 48, 12, 24, 40
    pw, ph = width - left - right, height - top - bottom

    def px(x: float, y: float) -> str:
        return f"{left + x * pw:.1f},{top + (1 - y) * ph:.1f}"

    points = " ".join(px(x, y) for x, y in zip(rc["coverage"], rc["risk"]))
    ticks = "".join(
        f'<text x="{left + t * pw:.1f}" y="{top + ph + 14}" text-anchor="middle">{t:g}</text>'
        f'<text x="{left - 6}" y="{top + (1 - t) * ph + 4:.1f}" text-anchor="end">{t:g}</text>'
        for t in (0, 0.5, 1)
    )
    return (
        f'<svg xmlns="http://www.w3.org/2000/svg" class="risk-coverage" viewBox="0 0 {width} {height}" '
        f'width="{width}" height="{height}" role="img" aria-label="risk-coverage curve">'
        f'<g font-size="11" font-family="sans-serif">{ticks}'
        f'<text x="{left + pw / 2:.1f}" y="{height - 6}" text-anchor="middle">accepted fraction (by p_correct)</text>'
        f'<text x="8" y="{top - 8}">error rate among accepted ({rc["n"]} items with known truth)</text></g>'
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="none" stroke="#000"/>'
        f'<polyline class="risk-curve" points="{points}" fill="none" stroke="#d73027" stroke-width="2"/></svg>'
    )
