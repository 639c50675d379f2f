"""Rectification: epipolar alignment on a distorted synthetic rig, identity, masks, sizes, the record dict.

The ``rectification.json`` file and ``open_rectified`` are tested in ``tests/io/test_rectification.py``.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.errors import InputError
from t2m.frontend.rectify import RectifiedSource, StereoRectifier, vertical_offset
from t2m.geometry.rig import make_calibration
from t2m.synthetic import SyntheticScene

MAX_VERTICAL_OFFSET_PX = 0.3  # the acceptance figure
GT_VERTICAL_TOL_PX = 1e-3  # exact projections: only the lens-model inversion error remains


def _rig(scene):
    rig = scene.rig
    return rig.calibration() if hasattr(rig, "calibration") else rig


@pytest.fixture(scope="module")
def distorted():
    scene = SyntheticScene(SynthConfig(width=320, height=256, frames=2, deform="tool", distort=True, seed=3))
    frame = scene.render(0, tracks=True)
    return scene, frame, StereoRectifier(_rig(scene))


def test_gt_points_share_rows_after_rectification(distorted):
    scene, frame, rect = distorted
    P_w = frame.tracks["points_3d"]
    uvl, _, inl = scene.project(P_w, 0, "left")
    uvr, _, inr = scene.project(P_w, 0, "right")
    ok = inl & inr
    assert ok.sum() > 100
    a, b = rect.rectify_points_left(uvl[ok]), rect.rectify_points_right(uvr[ok])
    assert np.max(np.abs(a[:, 1] - b[:, 1])) < GT_VERTICAL_TOL_PX
    assert np.median(np.abs(uvl[ok, 1] - uvr[ok, 1])) > 1.0  # the raw rig is not rectified: the test can fail
    # fB from the projection matrices turns disparity into the rectified depth
    z_rect = (frame.tracks["points_cam"][ok] @ rect.R1.T)[:, 2]
    np.testing.assert_allclose(rect.fB / (a[:, 0] - b[:, 0]), z_rect, rtol=1e-5)
    assert rect.baseline == pytest.approx(scene.cfg.baseline, rel=1e-9)
    assert rect.fB == pytest.approx(-rect.P2[0, 3]) and np.allclose(rect.K, rect.P1[:, :3])


def test_matched_features_vertical_offset(distorted):
    _, frame, rect = distorted
    left, right = rect.rectify_pair(frame.left, frame.right)
    mask = rect.rectify_mask(frame.mask_left)
    after = vertical_offset(left, right, mask)
    before = vertical_offset(frame.left, frame.right, frame.mask_left)
    assert after["matches"] >= 100
    assert after["median_px"] < MAX_VERTICAL_OFFSET_PX
    assert before["median_px"] > 1.0


def test_identity_for_a_rectified_rig():
    calib = make_calibration((64, 48), fx=50.0, baseline=0.004)
    rect = StereoRectifier(calib)
    assert rect.is_identity
    np.testing.assert_allclose(rect.K, calib.K_left, atol=1e-9)
    np.testing.assert_allclose(rect.R1, np.eye(3), atol=1e-12)
    assert rect.fB == pytest.approx(50.0 * 0.004) and rect.baseline == pytest.approx(0.004)
    rng = np.random.default_rng(0)
    left, right = rng.random((48, 64, 3), dtype=np.float32), rng.random((48, 64, 3), dtype=np.float32)
    L, R = rect.rectify_pair(left, right)
    assert np.array_equal(L, left) and np.array_equal(R, right)
    uv = rng.uniform(0, 40, (10, 2))
    np.testing.assert_allclose(rect.rectify_points_left(uv), uv, atol=1e-9)
    # the maps themselves are the pixel grid (not only the shortcut)
    gx, gy = np.meshgrid(np.arange(64, dtype=np.float32), np.arange(48, dtype=np.float32))
    assert np.abs(rect._map_left[0] - gx).max() < 1e-4 and np.abs(rect._map_left[1] - gy).max() < 1e-4


def test_mask_is_rectified_nearest_and_stays_boolean(distorted):
    scene, frame, rect = distorted
    rng = np.random.default_rng(1)
    blocks = rng.random((256 // 8, 320 // 8)) > 0.5
    raw = np.kron(blocks, np.ones((8, 8), bool))
    out = rect.rectify_mask(raw)
    assert out.dtype == bool and out.shape == raw.shape
    mx, my = rect._map_left
    ix, iy = np.rint(mx).astype(int), np.rint(my).astype(int)
    inside = (ix >= 0) & (ix < 320) & (iy >= 0) & (iy < 256)
    expected = np.zeros_like(raw)
    expected[inside] = raw[iy[inside], ix[inside]]
    # nearest with the left map: equal except where the map lands on a rounding tie
    assert np.mean(out == expected) > 0.999
    tool = rect.rectify_mask(frame.mask_left)
    assert 0.5 < tool.mean() < 1.0 and not rect.rectify_mask(np.zeros_like(raw)).any()


def test_resize_matches_a_resized_calibration():
    big = make_calibration((640, 512), fx=520.0, baseline=0.0055, cx=322.0, cy=250.0)
    big = type(big)(**{**big.__dict__, "dist_left": np.array([-0.1, 0.02, 0.0, 0.0, 0.0])})
    a = StereoRectifier(big, size=(320, 256))
    b = StereoRectifier(big.resized(320, 256))
    assert a.size == (320, 256) and a.input_size == (640, 512)
    np.testing.assert_allclose(a.K, b.K, rtol=1e-12) and np.testing.assert_allclose(a.fB, b.fB)
    assert a.fB == pytest.approx(0.5 * StereoRectifier(big).fB, rel=1e-3)
    uv_big = np.array([[100.0, 200.0], [500.0, 50.0]])
    np.testing.assert_allclose(a.rectify_points_left(uv_big), b.rectify_points_left((uv_big + 0.5) / 2 - 0.5),
                               atol=1e-9)
    img = np.zeros((512, 640, 3), np.float32)
    assert a.rectify_pair(img, img)[0].shape == (256, 320, 3)  # input at the calibration's size is resized
    with pytest.raises(InputError, match="expected 320x256"):
        a.rectify_pair(np.zeros((100, 100, 3), np.float32), img)
    with pytest.raises(InputError, match="aspect ratio"):
        StereoRectifier(big, size=(320, 240))


def test_record_dict_round_trip(distorted):
    _, _, rect = distorted
    rec = rect.to_dict(source="/data/seq")
    assert rec["source"] == "/data/seq" and rec["size"] == [320, 256] and rec["fB_px_m"] == rect.fB
    back = StereoRectifier.from_dict(rec, where="ws/rectification.json")
    np.testing.assert_array_equal(back._map_left[0], rect._map_left[0])
    np.testing.assert_array_equal(back.K, rect.K)
    with pytest.raises(InputError, match="ws/rectification.json: unsupported version"):
        StereoRectifier.from_dict({**rec, "version": 99}, where="ws/rectification.json")
    with pytest.raises(InputError, match="malformed rectification record"):
        StereoRectifier.from_dict({k: v for k, v in rec.items() if k != "K"}, where="ws/rectification.json")


def test_bad_arguments():
    calib = make_calibration((64, 48), fx=50.0, baseline=0.004)
    with pytest.raises(InputError, match="alpha"):
        StereoRectifier(calib, alpha=2.0)
    rect = StereoRectifier(calib)
    with pytest.raises(InputError, match=r"\(\.\.\., 2\)"):
        rect.rectify_points_left(np.zeros((3, 3)))
    with pytest.raises(InputError, match="mask must be"):
        rect.rectify_mask(np.zeros((48, 64, 3), bool))
    src = type("S", (), {"size": (10, 10)})()
    with pytest.raises(InputError, match="RectifiedSource"):
        RectifiedSource(src, rect)
    # NaN points pass through
    assert np.isnan(rect.rectify_points_left(np.array([[np.nan, 1.0]]))).all()
    _ = cv2  # noqa: F841
