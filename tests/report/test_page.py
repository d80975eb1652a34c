"""The report page's embedded JSON survives any text in the run's content."""

from __future__ import annotations

import json
import re

from geoloc.report.page import render

HOSTILE = "<!--<script>alert(1)</script>&amp;\u2028\u2029"


def test_embedded_json_round_trips_and_cannot_end_or_comment_out_its_script():
    content = {"items": [{"id": HOSTILE, "label": f"query {HOSTILE}"}], "title": HOSTILE}
    html = render(content, tiles=f"https://tiles.example/{{z}}/{{x}}/{{y}}.png?{HOSTILE}")
    scripts = re.findall(r'<script type="application/json" id="geoloc-data">(.*?)</script>', html, re.S)
    assert len(scripts) == 1
    embedded = scripts[0]
    for bad in ("<!--", "<script", "</", "\u2028", "\u2029", "&"):
        assert bad not in embedded
    parsed = json.loads(embedded)
    assert parsed["items"] == content["items"] and parsed["title"] == HOSTILE
    assert parsed["tiles"].endswith(HOSTILE)
