"""LK tracker: accuracy against ground-truth tracks, tool rejection, window/log bookkeeping, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.config import TrackingConfig
from t2m.errors import InputError
from t2m.frontend.tracking import LKTracker, TrackLog

WINDOW = 8
MAX_MEDIAN_ERR_PX = 0.5  # issue 3 acceptance
MIN_TRACKED = 0.90
MIN_TOOL_FLAGGED = 0.90
SEEDS = (0, 1)
WINDOW_STARTS = (4, 16, 28, 46)  # static, moving, static→moving, moving windows of the intermittent path


def evaluate(seq, starts=WINDOW_STARTS):
    """Seed the GT grid at each window start, track 7 frames, compare (see docs/frontend-motion.md)."""
    H, W = seq.images[0].shape[:2]
    tracker = LKTracker(TrackingConfig(window=WINDOW))
    errs, tracked, flagged = [], [], []
    for t0 in starts:
        tracker.reset()
        for k in range(WINDOW):
            t = t0 + k
            tracker.step(t, seq.images[t], seq.masks[t])
            if k == 0:
                g0 = seq.tracks[t0]
                ids = tracker.add_queries(np.clip(g0["points"], 0, [W - 1, H - 1]))
        tk = tracker.window()
        assert list(tk.frames) == list(range(t0, t0 + WINDOW))
        col = {int(i): j for j, i in enumerate(tk.track_id)}
        for k in range(1, WINDOW):
            g = seq.tracks[t0 + k]
            inside = ((g["points"] >= 0) & (g["points"] <= [W - 1, H - 1])).all(1)
            for n in range(len(ids)):
                vis = ids[n] >= 0 and bool(tk.visible[k, col[int(ids[n])]])
                if g["visible"][n] and g0["visible"][n]:
                    tracked.append(vis)
                    if vis:
                        errs.append(np.linalg.norm(tk.points[k, col[int(ids[n])]] - g["points"][n]))
                elif inside[n] and not g["visible"][n]:
                    flagged.append(not vis)
    return np.array(errs), np.array(tracked), np.array(flagged)


@pytest.mark.parametrize("seed", SEEDS)
def test_tracks_match_ground_truth(sequences, seed):
    errs, tracked, flagged = evaluate(sequences(seed))
    assert np.median(errs) <= MAX_MEDIAN_ERR_PX, np.median(errs)
    assert tracked.mean() >= MIN_TRACKED, tracked.mean()
    assert flagged.size > 50  # the tool does cover GT points
    assert flagged.mean() >= MIN_TOOL_FLAGGED, flagged.mean()


def test_no_live_track_on_the_tool(sequences):
    seq = sequences(0)
    tracker = LKTracker()
    for t in range(12):
        corr = tracker.step(t, seq.images[t], seq.masks[t])
        ids, pts, conf = tracker.live()
        ix, iy = np.round(pts).astype(int).T
        assert seq.masks[t][iy, ix].all()
        assert ((conf >= 0) & (conf <= 1)).all() and ((corr.confidence >= 0) & (corr.confidence <= 1)).all()
        if t > 0:
            assert corr.prev_frame == t - 1 and np.isin(corr.track_id, ids).all()


def test_window_and_log(sequences):
    seq = sequences(0)
    tracker, log = LKTracker(TrackingConfig(window=4)), TrackLog()
    for t in range(10):
        corr = tracker.step(t, seq.images[t], seq.masks[t])
        log.add(t, *tracker.live())
    win = tracker.window()
    assert win.points.shape[0] == 4 and list(win.frames) == [6, 7, 8, 9]
    assert win.points.dtype == np.float32 and win.visible.dtype == bool
    assert np.isnan(win.points[~win.visible]).all() and (win.confidence[~win.visible] == 0).all()
    dense = log.to_tracks()
    assert dense.points.shape[0] == 10
    # the log's last frame equals the live state and the window's last row
    j = np.searchsorted(dense.track_id, corr.track_id)
    np.testing.assert_array_equal(dense.points[-1, j], corr.cur)
    arrays = log.arrays()
    assert arrays["obs_points"].shape[0] == dense.visible.sum()
    with pytest.raises(InputError, match="exceeds"):
        log.to_tracks(max_cells=10)


def test_no_texture_and_full_tool_do_not_crash():
    tracker = LKTracker()
    flat = np.full((64, 80, 3), 0.5, np.float32)
    for t in range(3):
        corr = tracker.step(t, flat, np.zeros((64, 80), bool))  # tool everywhere
        assert len(corr) == 0 and corr.n_seeded == 0
    tracker.reset()
    for t in range(3):
        corr = tracker.step(t, flat)  # no texture: grid points die in LK (no gradient)
    assert len(corr) == 0 or (corr.confidence >= 0).all()


@pytest.mark.parametrize("image, mask, fragment", [
    (np.zeros((10, 12), np.float32), None, "H, W, 3"),
    (np.zeros((10, 12, 3), np.uint8), None, "float RGB"),
    (np.zeros((10, 12, 3), np.float32), np.ones((10, 11), bool), "mask must be"),
    (np.zeros((10, 12, 3), np.float32), np.ones((10, 12), np.uint8), "mask must be"),
])
def test_bad_frames_raise(image, mask, fragment):
    with pytest.raises(InputError, match=fragment):
        LKTracker().step(0, image, mask)


def test_frame_order_and_size_checked():
    tracker = LKTracker()
    img = np.zeros((32, 32, 3), np.float32)
    tracker.step(3, img)
    with pytest.raises(InputError, match="increase"):
        tracker.step(3, img)
    with pytest.raises(InputError, match="reset"):
        tracker.step(4, np.zeros((32, 40, 3), np.float32))


def test_a_border_wider_than_the_image_is_an_error():
    # Issue 16.4: tracking.border_px = 1000 silently left no usable pixel (no tracks, gate closed forever).
    tracker = LKTracker(TrackingConfig(border_px=40))
    with pytest.raises(InputError, match=r"tracking.border_px = 40: no pixel of a 80x64 image .* \(at most 31\)"):
        tracker.step(0, np.full((64, 80, 3), 0.5, np.float32))
    LKTracker(TrackingConfig(border_px=31)).step(0, np.full((64, 80, 3), 0.5, np.float32))


@pytest.mark.parametrize(("shape", "sigma", "tol"), [((480, 640), 128.0, 0.1), ((256, 320), 64.0, 0.1),
                                                    ((120, 160), 12.0, 0.0), ((24, 640), 128.0, 0.0)])
def test_wide_blur_equals_the_full_size_blur(shape, sigma, tol):
    """The local-contrast blurs run on an area-reduced image; against cv2's full-size blur, same borders."""
    import cv2

    from t2m.frontend.tracking import wide_blur

    rng = np.random.default_rng(4)
    x = (rng.random(shape) * 255).astype(np.float32)
    x[:, : shape[1] // 3] *= 0.3  # a dark third: the mirrored borders matter
    full = cv2.GaussianBlur(x, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    got = wide_blur(x, sigma)
    assert got.shape == x.shape and got.dtype == np.float32
    assert np.abs(got - full).max() <= tol
    # the reduction is not a no-op: a blur of the wrong width is far off
    assert np.abs(cv2.GaussianBlur(x, (0, 0), 0.8 * sigma, borderType=cv2.BORDER_REFLECT) - full).max() > 10 * tol


def test_local_contrast_is_invariant_to_exposure_and_lk_survives_it():
    """Issue 17: real footage changes exposure between frames; LK runs on the local-contrast image."""
    import cv2

    from t2m.frontend.tracking import local_contrast

    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.random((120, 160)).astype(np.float32), (0, 0), 2.0)
    tex = (tex - tex.min()) / (tex.max() - tex.min())
    grey = np.rint(40 + 120 * tex).astype(np.uint8)
    brighter = np.clip(np.rint(1.3 * grey.astype(np.float32) + 10), 0, 255).astype(np.uint8)
    a, b = local_contrast(grey, 16.0).astype(int), local_contrast(brighter, 16.0).astype(int)
    assert np.median(np.abs(a - b)) <= 1  # gain and offset removed (up to rounding)
    assert np.abs(a.astype(int) - 128).max() > 40  # the texture is kept

    # a 3 px shift with the exposure up 30 %: tracked with the normalisation, mostly lost without
    img0 = np.repeat((grey / 255.0).astype(np.float32)[..., None], 3, 2)
    shifted = np.roll(brighter, 3, axis=1)
    img1 = np.repeat((shifted / 255.0).astype(np.float32)[..., None], 3, 2)
    survived = {}
    for sigma in (0.2, 0.0):
        tr = LKTracker(TrackingConfig(normalize_sigma=sigma, border_px=8))
        tr.step(0, img0)
        corr = tr.step(1, img1)
        good = np.abs(corr.flow[:, 0] - 3.0) < 0.5
        survived[sigma] = int(good.sum())
    assert survived[0.2] >= 40 and survived[0.2] > 2 * survived[0.0]
