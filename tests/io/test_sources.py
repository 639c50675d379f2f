"""Frame sources: every layout yields RGB float frames lazily, with masks and poses; bad sequences raise."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.errors import CalibrationError, InputError, SequenceError, TrajectoryError
from t2m.io.sources import (
    FolderSource,
    Frame,
    StereoMISFramesSource,
    StereoMISVideoSource,
    detect_layout,
    open_sequence,
    read_image_rgb,
)

LOSSLESS = 0.0
LOSSY = 12 / 255  # mp4v / MJPEG colour error on flat colours


def check_colours(frame: Frame, kit, tol: float) -> None:
    cl, cr = kit.frame_colour(frame.index)
    np.testing.assert_allclose(frame.left.reshape(-1, 3).mean(0), cl / 255.0, atol=tol)
    np.testing.assert_allclose(frame.right.reshape(-1, 3).mean(0), cr / 255.0, atol=tol)


def test_pure_red_png_reads_as_red(tmp_path: Path, kit):
    red = np.zeros((4, 5, 3), np.uint8)
    red[..., 0] = 255  # RGB red
    kit.write_png_rgb(tmp_path / "red.png", red)
    img = read_image_rgb(tmp_path / "red.png")
    assert img.dtype == np.float32 and img.shape == (4, 5, 3)
    np.testing.assert_array_equal(img[0, 0], [1.0, 0.0, 0.0])


def test_frames_source_reads_pairs_masks_and_poses(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=4, w=32, h=24, masks=True, gt=True)
    src = open_sequence(seq)
    assert isinstance(src, StereoMISFramesSource) and src.layout == "stereomis-frames"
    assert len(src) == 4 and src.size == (32, 24) and src.has_masks and src.path == seq
    assert src.calibration.image_size == (32, 24) and src.calibration.baseline == pytest.approx(0.005)
    np.testing.assert_allclose(src.poses, kit.gt_poses(4), atol=1e-12)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 3] and [f.timestamp for f in frames] == [0.0, 1.0, 2.0, 3.0]
    for f in frames:
        assert f.left.dtype == np.float32 and f.left.shape == (24, 32, 3) and f.right.shape == (24, 32, 3)
        check_colours(f, kit, LOSSLESS)
        assert f.mask.dtype == bool and f.mask.shape == (24, 32)
        assert f.mask.sum() == 24 * (16 + f.index) and f.mask[:, 0].all() and not f.mask[:, -1].any()
    np.testing.assert_array_equal(src.frame(2).left, frames[2].left)  # random access


def test_iteration_is_lazy(tmp_path: Path, kit, monkeypatch):
    seq = kit.make_frames_seq(tmp_path / "seq", n=5)
    src = open_sequence(seq)
    reads = []
    real = src._read_pair
    monkeypatch.setattr(src, "_read_pair", lambda i: (reads.append(i), real(i))[1])
    it = iter(src)
    assert reads == []
    next(it)
    next(it)
    assert reads == [0, 1]


def test_video_source_lossy_lazy_and_seekable(tmp_path: Path, kit):
    seq = kit.make_video_seq(tmp_path / "vid", n=6, w=32, h=24)
    assert detect_layout(seq) == ("stereomis-video", seq / "vid.mp4")
    src = open_sequence(seq)
    assert isinstance(src, StereoMISVideoSource) and len(src) == 6 and src.size == (32, 24)
    assert src.poses is None and not src.has_masks
    assert src._cap is None  # nothing decoded at open
    frames = []
    for f in src:
        frames.append(f)
        assert src._next == f.index + 1  # one frame decoded at a time
        check_colours(f, kit, LOSSY)  # left top = red/green, right bottom = blue
        assert f.mask is None
    check_colours(src.frame(3), kit, LOSSY)  # seek back
    check_colours(src.frame(0), kit, LOSSY)
    src.close()
    with pytest.raises(InputError, match=r"frame index 6 out of range \[0, 6\)"):
        src.frame(6)


def test_video_file_path_and_masks_by_index(tmp_path: Path, kit):
    seq = kit.make_video_seq(tmp_path / "vid", n=3, w=32, h=24, fourcc="MJPG", ext=".avi")
    (seq / "masks").mkdir()
    for i in range(3):
        cv2.imwrite(str(seq / "masks" / f"{i:06d}l.png"), np.full((24, 32), 255 * (i % 2), np.uint8))
    src = open_sequence(seq / "vid.avi")  # a video path works too
    assert src.has_masks
    assert [bool(f.mask.all()) for f in src] == [False, True, False]


def test_odd_height_video_is_an_error(tmp_path: Path, kit):
    seq = tmp_path / "odd"
    seq.mkdir()
    kit.write_ideal_ini(seq, 32, 23)
    kit.write_mjpeg_avi(seq / "odd.avi", [np.zeros((47, 32, 3), np.uint8)] * 3)
    with pytest.raises(SequenceError, match=r"odd\.avi: frame height 47 is odd"):
        open_sequence(seq)


def test_folder_source(tmp_path: Path, kit):
    seq = tmp_path / "plain"
    for i in range(3):
        cl, cr = kit.frame_colour(i)
        kit.write_png_rgb(seq / "left" / f"img_{i:03d}.png", np.broadcast_to(cl, (10, 12, 3)).copy())
        kit.write_png_rgb(seq / "right" / f"img_{i:03d}.png", np.broadcast_to(cr, (10, 12, 3)).copy())
    kit.write_ideal_ini(seq, 12, 10)
    src = open_sequence(seq)
    assert isinstance(src, FolderSource) and src.layout == "folders" and len(src) == 3
    for f in src:
        check_colours(f, kit, LOSSLESS)


def test_resize_scales_frames_masks_and_calibration(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=2, w=32, h=24, masks=True)
    src = open_sequence(seq, size=(16, 12))
    f = src.frame(0)
    assert src.size == (16, 12) and f.left.shape == (12, 16, 3) and f.mask.shape == (12, 16)
    assert src.calibration.image_size == (16, 12)
    assert src.calibration.K_left[0, 2] == pytest.approx((16 - 1) / 2)
    check_colours(f, kit, 1e-6)


def test_left_right_mismatch_names_first_orphan(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=4)
    (seq / "video_frames" / "000002r.png").unlink()
    (seq / "video_frames" / "000003r.png").unlink()
    with pytest.raises(SequenceError) as exc:
        open_sequence(seq)
    msg = str(exc.value)
    assert msg.startswith(str(seq / "video_frames" / "000002l.png")) and "no right partner 000002r.png" in msg
    assert "4 left and 2 right" in msg


def test_folder_count_mismatch(tmp_path: Path, kit):
    seq = tmp_path / "plain"
    for i in range(3):
        kit.write_png_rgb(seq / "left" / f"{i}.png", np.zeros((4, 4, 3), np.uint8))
    kit.write_png_rgb(seq / "right" / "0.png", np.zeros((4, 4, 3), np.uint8))
    kit.write_ideal_ini(seq, 4, 4)
    with pytest.raises(SequenceError, match=r"left/1\.png: has no partner: .* has 3 images but .*right has 1"):
        open_sequence(seq)


def test_missing_masks_named_and_counted(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=5, masks=True)
    (seq / "masks" / "000001l.png").unlink()
    (seq / "masks" / "000004l.png").unlink()
    with pytest.raises(SequenceError) as exc:
        open_sequence(seq)
    msg = str(exc.value)
    assert msg.startswith(f"{seq / 'masks' / '000001l.png'}: mask missing") and "2 of 5 frames" in msg


def test_mask_size_mismatch(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=2, masks=True)
    cv2.imwrite(str(seq / "masks" / "000000l.png"), np.zeros((5, 5), np.uint8))
    with pytest.raises(SequenceError, match=r"000000l\.png: mask is 5x5 but the frames are 32x24"):
        open_sequence(seq)


def test_pose_count_and_format_errors(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=3)
    kit.write_groundtruth(seq / "groundtruth.txt", 2)
    with pytest.raises(SequenceError, match=r"groundtruth\.txt: 2 poses but the sequence has 3 frames"):
        open_sequence(seq)
    (seq / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 1\n2 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"groundtruth\.txt: line 2: expected 8 columns"):
        open_sequence(seq)


def test_corrupt_image_named(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=3)
    (seq / "video_frames" / "000001r.png").write_bytes(b"not a png")
    src = open_sequence(seq)  # only the first frame is looked at when opening
    with pytest.raises(SequenceError, match=r"000001r\.png: unreadable or corrupt image"):
        list(src)


def test_calibration_missing_or_wrong_size(tmp_path: Path, kit):
    seq = kit.make_frames_seq(tmp_path / "seq", n=2)
    (seq / "StereoCalibration.ini").unlink()
    with pytest.raises(CalibrationError, match=f"^{seq}: no calibration file found"):
        open_sequence(seq)
    kit.write_ideal_ini(seq, 64, 40)
    with pytest.raises(SequenceError, match=r"calibration is for 64x40 images but the frames .* "
                                            r"are 32x24, a different aspect ratio"):
        open_sequence(seq)


def test_calibration_same_aspect_is_rescaled(tmp_path: Path, kit, caplog):
    seq = kit.make_frames_seq(tmp_path / "seq", n=2)
    kit.write_ideal_ini(seq, 64, 48, fx=60.0, baseline_mm=5.0)  # the frames are 32x24: half the size
    with caplog.at_level("WARNING", logger="t2m.io.sources"):
        src = open_sequence(seq)
    assert "intrinsics rescaled" in caplog.text
    c = src.calibration
    assert c.image_size == (32, 24) and src.size == (32, 24)
    assert c.K_left[0, 0] == pytest.approx(30.0) and c.K_left[1, 1] == pytest.approx(30.0)
    assert c.K_left[0, 2] == pytest.approx(0.5 * (31.5 + 0.5) - 0.5)  # the centre stays the centre
    assert c.baseline == pytest.approx(0.005)
    # and --size on top of it scales from the frames' size
    src = open_sequence(seq, size=(16, 12))
    assert src.calibration.image_size == (16, 12) and src.calibration.K_left[0, 0] == pytest.approx(15.0)


def test_opencv_yaml_without_size_takes_frame_size(tmp_path: Path, kit):
    from t2m.geometry.rig import make_calibration
    from t2m.io.calibration import write_opencv_calibration

    seq = kit.make_frames_seq(tmp_path / "seq", n=2)
    (seq / "StereoCalibration.ini").unlink()
    write_opencv_calibration(seq / "endoscope_calibration.yaml", make_calibration((32, 24), fx=30.0, baseline=0.004))
    text = (seq / "endoscope_calibration.yaml").read_text()
    (seq / "endoscope_calibration.yaml").write_text(
        "\n".join(ln for ln in text.splitlines() if not ln.startswith(("image_width", "image_height"))) + "\n"
    )
    src = open_sequence(seq)
    assert src.calibration.image_size == (32, 24) and src.calibration.baseline == pytest.approx(0.004)


def test_no_layout(tmp_path: Path, kit):
    kit.write_ideal_ini(tmp_path, 4, 4)
    with pytest.raises(SequenceError, match="no frames found"):
        open_sequence(tmp_path)
    with pytest.raises(SequenceError, match="no such file or folder"):
        open_sequence(tmp_path / "nope")


def test_unpadded_folder_names_are_in_natural_order(tmp_path: Path, kit):
    """frame0 … frame11: frame 2 is the third frame, not frame10 (lexicographic order)."""
    seq = tmp_path / "unpadded"
    for i in range(12):
        grey = np.full((10, 12, 3), 10 * i, np.uint8)
        kit.write_png_rgb(seq / "left" / f"frame{i}.png", grey)
        kit.write_png_rgb(seq / "right" / f"frame{i}.png", grey)
    kit.write_ideal_ini(seq, 12, 10)
    with open_sequence(seq) as src:
        assert [p[0].name for p in src.frame_paths] == [f"frame{i}.png" for i in range(12)]
        np.testing.assert_allclose([src.frame(i).left.mean() * 255 for i in range(12)], 10 * np.arange(12), atol=0.5)
