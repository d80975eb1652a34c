"""File names made from item keys: bounded, distinct, inside their folder."""

from __future__ import annotations

from geoloc.run.safepath import MAX_STEM, safe_stem


def test_a_very_long_key_gets_a_bounded_stem_that_can_be_written_and_stays_distinct(tmp_path):
    plain, other = "q" * 5000, "q" * 4999 + "r"
    stems = {safe_stem(plain), safe_stem(other), safe_stem("é" * 5000)}
    assert len(stems) == 3
    for stem in stems:
        assert len(stem) <= MAX_STEM + 9 and "/" not in stem
        (tmp_path / f"{stem}.points").write_text("x")  # no "File name too long"
    assert safe_stem("q" * MAX_STEM) == "q" * MAX_STEM  # a plain key up to the bound stays itself
