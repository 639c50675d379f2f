"""Automatic image masks (t2m/frontend/borders.py): black borders, the circular vignette, real frames."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.chain import FrontEnd
from t2m.config import SynthConfig, load_config
from t2m.errors import InputError
from t2m.frontend.borders import detect_image_mask, fit_circle
from t2m.io.rectification import read_image_mask, write_image_mask
from t2m.synthetic import write_sequence

SMALL = Path(__file__).parent / "data" / "hamlyn6_small"


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.5)
    t = (t - t.min()) / (t.max() - t.min())
    return np.repeat((0.25 + 0.6 * t)[..., None], 3, 2)


def _painted(h: int = 240, w: int = 320, n: int = 3, seed: int = 0):
    """n textured frames with a black left/top border and a circular field of view with a dim vignette ring."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w]
    r = np.hypot(xx - 166.0, yy - 122.0)
    truth = r <= 110.0
    ring = np.clip((110.0 - r) / 12.0, 0.0, 1.0)  # the vignette: dims to black over its last 6 px
    frames = []
    for _ in range(n):
        img = _texture(rng, h, w) * np.where(truth, 0.35 + 0.65 * ring, 0.0)[..., None]
        frames.append(img.astype(np.float32))
    return frames, truth


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / (a | b).sum())


def test_circle_fit_recovers_a_known_circle():
    a = np.linspace(0, 1.5 * np.pi, 50)
    cx, cy, r = fit_circle(10 + 7 * np.cos(a), -3 + 7 * np.sin(a))
    assert (cx, cy, r) == pytest.approx((10, -3, 7), abs=1e-9)


def test_circular_vignette_found():
    frames, truth = _painted()
    m = detect_image_mask(frames)
    assert m.kind == "circle"
    assert iou(m.valid, truth) > 0.95
    assert m.circle == pytest.approx((166, 122, 110), abs=1.5)
    assert not m.valid[~truth].any()  # nothing outside the field of view is kept


def test_black_rectangular_border_found():
    rng = np.random.default_rng(1)
    frames, truth = [], np.zeros((96, 128), bool)
    truth[6:-3, 11:] = True
    for _ in range(3):
        f = _texture(rng, 96, 128)
        f[~truth] = 0.0
        frames.append(f)
    m = detect_image_mask(frames, margin=0)
    assert m.kind == "border" and iou(m.valid, truth) > 0.99
    # the margin only erodes away from the border, not at the image edge
    m2 = detect_image_mask(frames, margin=2)
    assert m2.valid[-6, -1] and m2.valid[40, -1] and not m2.valid[7, 12] and m2.valid[9, 14]


def test_dark_tissue_inside_and_textured_constant_pixels_are_kept():
    rng = np.random.default_rng(2)
    f = _texture(rng, 80, 100)
    f[30:50, 40:60] = 0.0  # a dark vessel / shadow inside the view: not connected to the edge
    m = detect_image_mask([f, f.copy(), f.copy()])  # a resting camera: every pixel constant, but textured
    assert m.kind == "none" and m.valid.all()


def test_almost_black_sequence_refused_and_bad_input():
    f = np.zeros((40, 50, 3), np.float32)
    f[18:22, 23:27] = 0.5
    m = detect_image_mask([f])
    assert m.valid.all() and "refused" in m.reason
    with pytest.raises(InputError, match="no frames"):
        detect_image_mask([])
    with pytest.raises(InputError, match="RGB"):
        detect_image_mask([np.zeros((4, 4))])


def _small_frames() -> list[np.ndarray]:
    return [cv2.imread(str(p))[..., ::-1] for p in sorted((SMALL / "left").glob("*.png"))]


def test_real_frames_border_and_no_border():
    frames = _small_frames()
    m = detect_image_mask(frames)
    # hamlyn6 carries a black rectification border (about 55 px left, 10 top, 5 bottom at 640x480)
    assert m.kind == "border" and 0.10 < m.fraction_masked < 0.25
    bright = np.stack(frames).max(axis=(0, 3)) > 30
    assert m.valid[bright].mean() > 0.96  # the tissue is kept (less the 2 px margin along the border)
    assert not m.valid[~bright & ~m.valid].any()
    assert m.valid[20:-10, 40:-10].all()
    # a crop of the same frames without the border: all valid
    crop = detect_image_mask([f[15:-10, 40:-5] for f in frames])
    assert crop.kind == "none" and crop.valid.all()


def test_image_mask_file_round_trip(tmp_path: Path):
    mask = np.zeros((24, 32), bool)
    mask[3:, 5:] = True
    assert write_image_mask(tmp_path, mask) == tmp_path / "image_mask.png"
    assert np.array_equal(read_image_mask(tmp_path, (32, 24)), mask)
    with pytest.raises(InputError, match="image_mask.png: 32x24"):
        read_image_mask(tmp_path, (64, 48))
    write_image_mask(tmp_path, None)
    assert read_image_mask(tmp_path) is None


@pytest.fixture(scope="module")
def bordered(tmp_path_factory) -> tuple[Path, np.ndarray]:
    """A synthetic sequence with a black border and a circular field of view painted on both views."""
    seq = tmp_path_factory.mktemp("borders") / "seq"
    write_sequence(SynthConfig(frames=4, width=160, height=128, deform="none", motion="moving", pngs=True), seq,
                   progress=False)
    yy, xx = np.mgrid[0:128, 0:160]
    truth = (np.hypot(xx - 82.0, yy - 64.0) <= 70.0) & (xx >= 10)
    for p in sorted(seq.rglob("*.png")):
        if "mask" in p.parts[-2]:
            continue
        img = cv2.imread(str(p))
        img[~truth] = 0
        cv2.imwrite(str(p), img)
    return seq, truth


def test_front_end_masks_the_border_no_tracks_no_depth(bordered):
    seq, truth = bordered
    with FrontEnd.open(seq, load_config()) as fe:
        assert fe.border is not None and fe.border.kind in ("circle", "border")
        # every painted pixel masked; the 2 px margin costs ~6 % IoU at this small size
        assert not fe.image_mask[~truth].any() and iou(fe.image_mask, truth) > 0.9
        for t in range(3):
            step = fe.step(t)
            assert not (step.depth[~fe.image_mask] > 0).any()
            assert not step.frame.mask[~fe.image_mask].any()
            ids, uv, _ = fe.odometry.tracker.live()
            ix, iy = np.rint(uv[:, 0]).astype(int), np.rint(uv[:, 1]).astype(int)
            assert len(uv) > 10 and fe.image_mask[iy, ix].all()
    with FrontEnd.open(seq, load_config(overrides=["rectify.auto_mask=false"])) as fe:
        assert fe.image_mask is None and fe.border is None
