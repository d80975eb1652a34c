"""``geoloc report`` on a run folder whose files are corrupt names the file."""

from __future__ import annotations

import json


def test_a_corrupt_run_file_or_record_is_named(run_cli, tmp_path):
    (tmp_path / "frames.jsonl").write_text("")
    (tmp_path / "run.json").write_text('{"bad')
    res = run_cli(["report", tmp_path])
    assert res.exit_code == 1 and res.stderr.startswith(f"error: {tmp_path / 'run.json'}: not valid JSON ("), res.stderr
    (tmp_path / "run.json").write_text("{}")
    (tmp_path / "frames.jsonl").write_text(json.dumps({"key": "r/x"}) + "\n")
    res = run_cli(["report", tmp_path])
    assert res.exit_code == 1
    assert res.stderr.startswith(f"error: {tmp_path / 'frames.jsonl'}: line 1 is not a valid record ("), res.stderr
