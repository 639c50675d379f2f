"""Calibration readers: StereoMIS .ini and OpenCV YAML/XML parse, round-trip, and reject malformed files."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.errors import CalibrationError, InputError
from t2m.geometry.rig import make_calibration
from t2m.io.calibration import (
    find_calibration,
    read_calibration,
    read_opencv_calibration,
    read_stereomis_ini,
    write_opencv_calibration,
    write_stereomis_ini,
)

EXACT = 1e-12


def test_stereomis_ini_parses_hand_written_fixture(tmp_path: Path, kit):
    path = kit.write_ini(tmp_path / "StereoCalibration.ini")
    c = read_stereomis_ini(path)
    assert c.image_size == (32, 24)
    np.testing.assert_array_equal(c.K_left, [[40.5, 0, 15.75], [0, 41.25, 11.5], [0, 0, 1]])
    np.testing.assert_array_equal(c.K_right, [[40.0, 0, 16.25], [0, 40.75, 12.0], [0, 0, 1]])
    # kc_0..kc_7 are OpenCV's k1 k2 p1 p2 k3 k4 k5 k6, in file order
    np.testing.assert_array_equal(c.dist_left, [-0.1, 0.02, 0.001, -0.002, 0.003, 0, 0, 0])
    np.testing.assert_array_equal(c.dist_right, [-0.09, 0.01, 0, 0, 0, 0.004, 0, 0])
    np.testing.assert_allclose(c.R, kit.INI_R, atol=EXACT)
    np.testing.assert_allclose(c.T, kit.INI_T_MM * 1e-3, atol=EXACT)  # mm in the file, m inside
    assert c.baseline == pytest.approx(np.linalg.norm(kit.INI_T_MM) * 1e-3, rel=1e-12)
    assert c.source == path and c.has_distortion and not c.looks_rectified


def test_stereomis_round_trip(tmp_path: Path, kit):
    c = read_stereomis_ini(kit.write_ini(tmp_path / "a.ini"))
    write_stereomis_ini(tmp_path / "b.ini", c)
    c2 = read_stereomis_ini(tmp_path / "b.ini")
    assert c2.image_size == c.image_size
    for name in ("K_left", "K_right", "dist_left", "dist_right", "R"):
        np.testing.assert_array_equal(getattr(c2, name), getattr(c, name))
    np.testing.assert_allclose(c2.T, c.T, rtol=0, atol=1e-15)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.ini", "b.ini"]  # atomic: no temporaries left


def test_write_ini_pads_five_coefficients_to_eight(tmp_path: Path):
    c = make_calibration((64, 48), fx=50.0, baseline=0.004)
    write_stereomis_ini(tmp_path / "c.ini", c)
    c2 = read_stereomis_ini(tmp_path / "c.ini")
    assert c2.dist_left.shape == (8,) and not c2.has_distortion and c2.looks_rectified
    np.testing.assert_allclose(c2.T, [-0.004, 0, 0], atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        ({"drop": [("StereoRight", "T_2")]}, "[StereoRight] is missing key T_2"),
        ({"drop": [("StereoLeft", "kc_7")]}, "[StereoLeft] is missing key kc_7"),
        ({"drop": ["StereoRight"]}, "missing section [StereoRight]"),
        ({"override": {("StereoLeft", "fc_x"): "forty"}}, "[StereoLeft] fc_x is not a number: 'forty'"),
        ({"override": {("StereoLeft", "fc_y"): "nan"}}, "[StereoLeft] fc_y is not finite"),
        ({"override": {("StereoRight", "fc_x"): "-40"}}, "[StereoRight] fc_x must be a positive focal length"),
        ({"override": {("StereoRight", "res_x"): "33"}}, "differs from [StereoRight] res 33x24"),
        ({"R": np.diag([1.0, 1.0, 1.1])}, "R is not orthonormal"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, "R is a reflection"),
    ],
)
def test_stereomis_rejects_malformed(tmp_path: Path, kit, kwargs, expected):
    path = kit.write_ini(tmp_path / "calib.ini", **kwargs)
    with pytest.raises(CalibrationError) as exc:
        read_stereomis_ini(path)
    msg = str(exc.value)
    assert msg.startswith(f"{path}: ") and expected in msg


def test_stereomis_rejects_non_ini_and_missing(tmp_path: Path):
    bad = tmp_path / "calib.ini"
    bad.write_text("fc_x = 1\n")  # no section header
    with pytest.raises(CalibrationError, match=r"calib\.ini: not a valid INI file"):
        read_stereomis_ini(bad)
    with pytest.raises(CalibrationError, match="calibration file not found"):
        read_stereomis_ini(tmp_path / "nope.ini")


def _write_fs(path: Path, size_nodes: dict, T_scale: float = 1.0, drop=(), R=None):
    """An OpenCV FileStorage stereo calibration, written with cv2 itself."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for k, v in size_nodes.items():
        fs.write(k, v)
    nodes = {
        "M1": np.array([[500.0, 0, 319.5], [0, 502.0, 239.5], [0, 0, 1]]),
        "D1": np.array([[-0.2, 0.05, 0.001, 0.0, 0.01]]),
        "M2": np.array([[505.0, 0, 322.0], [0, 506.0, 241.0], [0, 0, 1]]),
        "D2": np.array([[-0.21, 0.04, 0.0, 0.001, 0.0]]),
        "R": np.eye(3) if R is None else R,
        "T": np.array([[-4.5], [0.02], [0.1]]) * T_scale,
    }
    for k, v in nodes.items():
        if k not in drop:
            fs.write(k, v)
    fs.release()
    return nodes


@pytest.mark.parametrize("ext", [".yaml", ".xml"])
@pytest.mark.parametrize(
    "size_nodes",
    [
        {"image_width": 640, "image_height": 480},
        {"width": 640, "height": 480},
        {"image_size": np.array([[640.0, 480.0]])},
        {"imageSize": np.array([640, 480], np.int32).reshape(1, 2)},
    ],
    ids=["image_width", "width", "image_size", "imageSize"],
)
def test_opencv_parses_cv2_written_fixture(tmp_path: Path, ext, size_nodes):
    path = tmp_path / f"endoscope_calibration{ext}"
    nodes = _write_fs(path, size_nodes)
    c = read_calibration(path)  # dispatch on the extension
    assert c.image_size == (640, 480)
    np.testing.assert_array_equal(c.K_left, nodes["M1"])
    np.testing.assert_array_equal(c.K_right, nodes["M2"])
    np.testing.assert_array_equal(c.dist_left, nodes["D1"].ravel())
    np.testing.assert_array_equal(c.dist_right, nodes["D2"].ravel())
    np.testing.assert_allclose(c.T, nodes["T"].ravel() * 1e-3, atol=EXACT)  # default: T in mm


def test_opencv_size_sequence_and_units(tmp_path: Path):
    path = tmp_path / "calibration.yaml"
    path.write_text(
        "%YAML:1.0\n---\nsize: [64, 48]\n"
        "M1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 50., 0., 31.5, 0., 50., 23.5, 0., 0., 1. ]\n"
        "D1: !!opencv-matrix\n   rows: 1\n   cols: 4\n   dt: d\n   data: [ 0., 0., 0., 0. ]\n"
        "M2: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 50., 0., 31.5, 0., 50., 23.5, 0., 0., 1. ]\n"
        "D2: !!opencv-matrix\n   rows: 1\n   cols: 4\n   dt: d\n   data: [ 0., 0., 0., 0. ]\n"
        "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]\n"
        "T: !!opencv-matrix\n   rows: 3\n   cols: 1\n   dt: d\n   data: [ -0.005, 0., 0. ]\n"
    )
    c = read_opencv_calibration(path, units="m")
    assert c.image_size == (64, 48) and c.baseline == pytest.approx(0.005, rel=1e-12)
    assert c.looks_rectified
    # the same file read in mm: a 0.005 mm baseline, no endoscope's: refused
    with pytest.raises(CalibrationError, match=r"baseline 0.005 mm is outside 0.5..50 mm.*\(is T in mm\?\)"):
        read_opencv_calibration(path, units="mm")
    assert read_opencv_calibration(path, units="mm", rig="any").baseline == pytest.approx(5e-6, rel=1e-12)


def test_opencv_without_size_takes_the_given_size(tmp_path: Path):
    path = tmp_path / "endoscope_calibration.yaml"
    _write_fs(path, {})
    with pytest.raises(CalibrationError, match=r"endoscope_calibration\.yaml: no image size"):
        read_opencv_calibration(path)
    assert read_opencv_calibration(path, image_size=(1280, 1024)).image_size == (1280, 1024)


def test_opencv_write_read_round_trip(tmp_path: Path, kit):
    c = read_stereomis_ini(kit.write_ini(tmp_path / "a.ini"))
    for ext in (".yaml", ".xml"):
        write_opencv_calibration(tmp_path / f"c{ext}", c)
        c2 = read_opencv_calibration(tmp_path / f"c{ext}")
        assert c2.image_size == c.image_size
        for name in ("K_left", "K_right", "dist_left", "dist_right", "R"):
            np.testing.assert_allclose(getattr(c2, name), getattr(c, name), rtol=0, atol=EXACT)
        np.testing.assert_allclose(c2.T, c.T, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "kwargs, expected",
    [
        ({"drop": ["T"]}, "missing node T"),
        ({"drop": ["M2"]}, "missing node M2"),
        ({"R": np.diag([1.0, 0.5, 1.0])}, "R is not orthonormal"),
        ({"R": np.eye(2)}, "node R must be 3x3"),
    ],
)
def test_opencv_rejects_malformed(tmp_path: Path, kwargs, expected):
    path = tmp_path / "bad.yaml"
    _write_fs(path, {"width": 640, "height": 480}, **kwargs)
    with pytest.raises(CalibrationError) as exc:
        read_opencv_calibration(path)
    assert str(exc.value).startswith(f"{path}: ") and expected in str(exc.value)


def test_opencv_rejects_non_numeric_and_garbage(tmp_path: Path):
    path = tmp_path / "bad.yaml"
    path.write_text("%YAML:1.0\n---\nwidth: 64\nheight: 48\nM1: [1, 2, x]\n")
    with pytest.raises(CalibrationError, match=r"bad\.yaml: .*M1"):
        read_opencv_calibration(path)
    garbage = tmp_path / "garbage.xml"
    garbage.write_text("<?xml version='1.0'?><opencv_storage><M1>")
    with pytest.raises(CalibrationError, match=r"garbage\.xml: "):
        read_calibration(garbage)
    unknown = tmp_path / "calib.txt"
    unknown.write_text("hello\n")
    with pytest.raises(CalibrationError, match=r"calib\.txt: unknown calibration format"):
        read_calibration(unknown)


def test_find_calibration_names_the_folder(tmp_path: Path, kit):
    with pytest.raises(CalibrationError, match=f"{tmp_path}: no calibration file found"):
        find_calibration(tmp_path)
    _write_fs(tmp_path / "endoscope_calibration.yaml", {"width": 640, "height": 480})
    assert find_calibration(tmp_path).name == "endoscope_calibration.yaml"
    kit.write_ini(tmp_path / "StereoCalibration.ini")
    assert find_calibration(tmp_path).name == "StereoCalibration.ini"  # StereoMIS first


def test_summary_values(tmp_path: Path, kit):
    c = read_stereomis_ini(kit.write_ini(tmp_path / "calib.ini"))
    s = c.summary()
    assert (s["width"], s["height"], s["fx"], s["fy"], s["cx"], s["cy"]) == (32, 24, 40.5, 41.25, 15.75, 11.5)
    assert s["baseline_m"] == pytest.approx(np.linalg.norm(kit.INI_T_MM) * 1e-3)
    assert s["fB_px_m"] == pytest.approx(40.5 * s["baseline_m"])
    assert s["distortion"] is True and s["rectified_like"] is False and s["source"] == str(tmp_path / "calib.ini")


@pytest.mark.parametrize(
    "fx, baseline, warned",
    [
        (50.0, 0.004, []),
        (5000.0, 0.004, ["K_left: fx = 5000 px gives a 0.733 deg field of view", "K_right: fx = 5000 px"]),
    ],
)
def test_implausible_rigs_are_warned_about_naming_the_file(tmp_path: Path, caplog, fx, baseline, warned):
    # Issue 16.2: the StereoMIS ini reader warns too (as the OpenCV one did for a small baseline only).
    path = tmp_path / "StereoCalibration.ini"
    write_stereomis_ini(path, make_calibration((64, 48), fx=fx, baseline=baseline))
    with caplog.at_level("WARNING", logger="t2m.io.calibration"):
        read_stereomis_ini(path)
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == len(warned), messages
    for m, fragment in zip(messages, warned):
        assert m.startswith(f"{path}: ") and fragment in m, m


def _rig(R=np.eye(3), fx=(500.0, 500.0), fy=(500.0, 500.0), baseline=0.005) -> object:
    """A 640x480 rig; ``fx``/``fy``: (left, right) px; ``baseline`` m along -x turned by ``R``."""
    c = make_calibration((640, 480), fx=500.0, baseline=baseline)
    K_left, K_right = c.K_left.copy(), c.K_right.copy()
    K_left[0, 0], K_right[0, 0], K_left[1, 1], K_right[1, 1] = fx[0], fx[1], fy[0], fy[1]
    return replace(c, K_left=K_left, K_right=K_right, R=np.asarray(R, float), T=np.asarray(R) @ c.T)


def _rot_y(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


@pytest.mark.parametrize("ext", [".ini", ".yaml"])
@pytest.mark.parametrize("calib, message", [
    # a real da Vinci file in another convention: 150 deg apart, right focal length 2.7 x the left, 6 m baseline
    (_rig(_rot_y(150.0), fx=(1000.0, 2700.0), fy=(1000.0, 2700.0), baseline=6.0),
     r"R turns the right camera 150 deg from the left, more than the 30 deg .* \(and 2 more\)"),
    (_rig(_rot_y(150.0), fx=(1000.0, 2700.0), fy=(1000.0, 2700.0), baseline=0.006),  # the baseline / 1000
     r"R turns the right camera 150 deg"),
    (_rig(fx=(1000.0, 2700.0), fy=(1000.0, 2700.0)), r"the right camera's fx \(2700 px\) is 2.7 x the left's"),
    (_rig(fx=(500.0, 500.0), fy=(5000.0, 5000.0)), r"K_left: fx / fy = 500 / 5000 = 0.1, no camera's pixels"),
    (_rig(baseline=6.0), r"baseline 6000 mm is outside 0.5..50 mm"),
    (_rig(baseline=0.0001), r"baseline 0.1 mm is outside 0.5..50 mm"),
])
def test_what_no_stereo_endoscope_can_be_is_refused_naming_file_and_number(tmp_path, monkeypatch, ext, calib,
                                                                           message):
    monkeypatch.delenv("T2M_RIG", raising=False)
    path = tmp_path / f"calib{ext}"
    (write_stereomis_ini if ext == ".ini" else write_opencv_calibration)(path, calib)
    with pytest.raises(CalibrationError, match=rf"^{str(path)}: {message}.*; for a rig that is no endoscope set "
                                               r"T2M_RIG=any$"):
        read_calibration(path)


@pytest.mark.parametrize("calib", [_rig(_rot_y(40.0)), _rig(baseline=0.11), _rig(fx=(500.0, 800.0)),
                                   _rig(fy=(250.0, 250.0), fx=(700.0, 700.0))])
def test_other_rigs_read_with_warnings_under_t2m_rig_any(tmp_path, monkeypatch, caplog, calib):
    path = tmp_path / "calib.yaml"
    write_opencv_calibration(path, calib)
    with pytest.raises(CalibrationError):
        read_calibration(path, rig="endoscope")
    monkeypatch.setenv("T2M_RIG", "any")
    with caplog.at_level("WARNING", logger="t2m.io.calibration"):
        c = read_calibration(path)
    np.testing.assert_allclose(c.R, calib.R, atol=1e-9)
    warned = [r.getMessage() for r in caplog.records]
    assert warned and all(m.startswith(f"{path}: ") for m in warned), warned


def test_limits_hold_just_inside_and_a_bad_rig_kind_is_named(tmp_path, monkeypatch):
    monkeypatch.delenv("T2M_RIG", raising=False)
    path = tmp_path / "calib.yaml"
    # toed in 25 deg, lenses 1.4 x apart, half-height fields (fx / fy = 2), 0.6 and 45 mm: all an endoscope may be
    for c in (_rig(_rot_y(25.0)), _rig(fx=(500.0, 700.0), fy=(500.0, 700.0)), _rig(fy=(250.0, 250.0)),
              _rig(baseline=0.0006), _rig(baseline=0.045)):
        write_opencv_calibration(path, c)
        read_calibration(path)
    monkeypatch.setenv("T2M_RIG", "wide")
    with pytest.raises(InputError, match=r"^T2M_RIG='wide': must be one of endoscope, any"):
        read_calibration(path)


def test_t2m_info_refuses_a_nonsense_calibration(tmp_path, monkeypatch, capsys):
    from t2m.cli.main import main
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    monkeypatch.delenv("T2M_RIG", raising=False)
    seq = tmp_path / "seq"
    write_sequence(SynthConfig(frames=2, width=64, height=48, pngs=True), seq, progress=False)
    (seq / "StereoCalibration.ini").unlink()
    write_stereomis_ini(seq / "StereoCalibration.ini", replace(_rig(_rot_y(150.0)), image_size=(64, 48)))
    assert main(["info", str(seq)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"t2m: error: {seq / 'StereoCalibration.ini'}: R turns the right camera 150 deg from the left, "
                   "more than the 30 deg of any stereo endoscope; for a rig that is no endoscope set T2M_RIG=any"]


def test_an_absurd_focal_length_is_an_error_naming_the_file(tmp_path: Path, kit):
    # Issue 16.17: fx = 1e300 failed later as "SGBMDepth: fB ... inf", naming no file.
    path = kit.write_ini(tmp_path / "calib.ini", override={("StereoLeft", "fc_x"): "1e300"})
    with pytest.raises(CalibrationError, match=rf"^{str(path)}: K_left: focal length fx=1e\+300.*implausible"):
        read_stereomis_ini(path)


def test_the_monocular_reader_refuses_pixels_far_from_square(tmp_path, monkeypatch):
    from t2m.geometry.rig import MonoCalibration
    from t2m.io.monocular import read_mono_calibration, write_mono_calibration

    monkeypatch.delenv("T2M_RIG", raising=False)
    path = tmp_path / "camera.yaml"
    write_mono_calibration(path, MonoCalibration((64, 48), np.array([[50.0, 0, 32], [0, 500.0, 24], [0, 0, 1]]),
                                                 np.zeros(0)))
    with pytest.raises(CalibrationError, match=rf"^{str(path)}: K: fx / fy = 50 / 500 = 0.1"):
        read_mono_calibration(path)
    monkeypatch.setenv("T2M_RIG", "any")
    assert read_mono_calibration(path)[0].K[1, 1] == 500.0
