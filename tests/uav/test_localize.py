"""The frame reader's messages say what is wrong with the file."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from geoloc.errors import RasterReadError
from geoloc.uav.localize import read_frame


def _png(path, h, w):
    cv2.imwrite(str(path), np.full((h, w, 3), 90, np.uint8))
    return path


def test_a_folder_a_tiny_image_and_an_oversized_one_are_named_as_such(tmp_path, monkeypatch):
    with pytest.raises(RasterReadError, match="is a folder, not a frame image"):
        read_frame(tmp_path)
    with pytest.raises(RasterReadError, match=r"frame of 1×1 px is too small to match \(at least 8×8 px\)"):
        read_frame(_png(tmp_path / "dot.png", 1, 1))
    big = _png(tmp_path / "big.png", 40, 50)
    assert read_frame(big).shape == (40, 50, 3)
    monkeypatch.setenv("GEOLOC_MAX_IMAGE_PIXELS", "1999")
    with pytest.raises(RasterReadError, match="image of 50×40 px is over the limit of 1,999 pixels"):
        read_frame(big)


def test_a_frame_s_pose_is_its_gps_yaw_and_altitude(tmp_path):
    from geoloc.uav.frames import Frame, Pose

    f = Frame("f1", 1, tmp_path / "f1.jpg", lon=8.5, lat=47.4, alt=120.0, yaw=30.0, pitch=-5.0)
    assert f.pose == Pose(8.5, 47.4, yaw=30.0, alt=120.0)
    assert Pose(8.5, 47.4).yaw is None and Pose(8.5, 47.4).alt is None  # not recorded
