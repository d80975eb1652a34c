import cv2
import numpy as np

from geoloc.imagefile import truncated, truncation


def _encoded(ext: str) -> bytes:
    rng = np.random.default_rng(0)
    ok, buf = cv2.imencode(ext, rng.integers(0, 255, (64, 80, 3), dtype=np.uint8))
    assert ok
    return buf.tobytes()


def test_complete_files_pass_and_cut_ones_are_named_truncated(tmp_path):
    for ext, kind in ((".jpg", "JPEG"), (".png", "PNG")):
        data = _encoded(ext)
        whole, cut = tmp_path / f"whole{ext}", tmp_path / f"cut{ext}"
        whole.write_bytes(data)
        cut.write_bytes(data[: len(data) * 2 // 3])
        assert truncation(whole) is None
        marker = "end-of-image marker" if kind == "JPEG" else "IEND chunk"
        assert truncation(cut) == f"truncated {kind} file (no {marker}; {cut.stat().st_size} bytes)"
        assert truncated(cut, "query photo").startswith(f"query photo: {cut}: truncated {kind}")


def test_padding_after_the_jpeg_end_other_formats_and_missing_files_pass(tmp_path):
    padded = tmp_path / "padded.jpg"
    padded.write_bytes(_encoded(".jpg") + b"\x00" * 100)
    assert truncation(padded) is None
    other = tmp_path / "x.tif"
    other.write_bytes(b"II*\x00" + b"\x01" * 50)
    assert truncation(other) is None
    assert truncation(tmp_path / "missing.jpg") is None
