"""The rig data types: StereoCalibration (resizing, contract checks) and Frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from t2m.errors import CalibrationError
from t2m.geometry.rig import Frame, StereoCalibration, make_calibration, validate_calibration

EXACT = 1e-12


def test_resized_keeps_pixel_centre_convention():
    c = make_calibration((640, 512), fx=400.0, baseline=0.005, cx=300.0, cy=250.0)
    r = c.resized(320, 256)
    assert r.image_size == (320, 256)
    # x' = s (x + 0.5) - 0.5, f' = s f
    np.testing.assert_allclose(r.K_left, [[200.0, 0, 0.5 * 300.5 - 0.5], [0, 200.0, 0.5 * 250.5 - 0.5], [0, 0, 1]])
    # the image centre maps to the image centre, and a round trip restores K
    centre = make_calibration((640, 512), fx=400.0, baseline=0.005).resized(320, 256)
    assert centre.K_left[0, 2] == pytest.approx((320 - 1) / 2) and centre.K_left[1, 2] == pytest.approx((256 - 1) / 2)
    np.testing.assert_allclose(r.resized(640, 512).K_left, c.K_left, atol=EXACT)
    np.testing.assert_array_equal(r.T, c.T)


def test_validation_of_constructed_calibration():
    good = make_calibration((64, 48), fx=50.0, baseline=0.005)
    with pytest.raises(CalibrationError, match="K_left: focal lengths must be positive"):
        validate_calibration(StereoCalibration(**{**good.__dict__, "K_left": np.diag([0.0, 50.0, 1.0])}))
    with pytest.raises(CalibrationError, match="T must have shape"):
        validate_calibration(StereoCalibration(**{**good.__dict__, "T": np.zeros(2)}))


def test_frame_is_a_frozen_record():
    f = Frame(index=3, left=np.zeros((2, 2, 3), np.float32), right=np.zeros((2, 2, 3), np.float32), mask=None,
              timestamp=3.0)
    assert (f.index, f.mask, f.timestamp) == (3, None, 3.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.index = 4
