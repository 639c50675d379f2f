"""Depth: SGBM accuracy on the synthetic tool scene, masks and bad input, precomputed maps, the CLI stage.

Reading precomputed map files (``t2m.io.depth``) is tested in ``tests/io/test_depth_maps.py``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from t2m.cli import main as cli_main
from t2m.config import ConfigError, DepthConfig, SynthConfig
from t2m.errors import InputError
from t2m.frontend.depth import DepthResult, PrecomputedDepth, SGBMDepth, disparity_range, make_estimator
from t2m.frontend.rectify import StereoRectifier
from t2m.synthetic import SyntheticScene, write_sequence

MAX_MEDIAN_REL_ERROR = 0.01  # the issue: median |z - z_gt| under 1 % of depth
MIN_TISSUE_COVERAGE = 0.90  # the issue: >= 90 % of tissue pixels get a depth
NOISE_SIGMA = 2.0 / 255.0  # like the written synthetic frames


def _rig(scene):
    rig = scene.rig
    return rig.calibration() if hasattr(rig, "calibration") else rig


@pytest.fixture(scope="module")
def tool_scene():
    scene = SyntheticScene(SynthConfig(width=320, height=256, frames=30, deform="tool", motion="moving", seed=0))
    rect = StereoRectifier(_rig(scene))
    assert rect.is_identity  # the default synthetic rig is rectified: GT depth is in the rectified camera
    rng = np.random.default_rng(0)
    frames = []
    for t in (0, 14):
        f = scene.render(t)
        noisy = [np.clip(v + rng.normal(0.0, NOISE_SIGMA, v.shape), 0, 1).astype(np.float32) for v in (f.left, f.right)]
        frames.append((noisy[0], noisy[1], f.depth_left, f.mask_left))
    return rect, frames


def test_sgbm_accuracy_and_coverage_on_tissue(tool_scene):
    rect, frames = tool_scene
    est = SGBMDepth.from_rectifier(rect)
    for left, right, z_gt, tissue in frames:
        res = est.estimate(left, right, tissue)
        assert isinstance(res, DepthResult) and res.depth.dtype == np.float32 and res.depth.shape == z_gt.shape
        assert np.array_equal(res.valid, res.depth > 0) and not res.valid[~tissue].any()
        v = res.valid
        rel = np.abs(res.depth[v] - z_gt[v]) / z_gt[v]
        assert np.median(rel) < MAX_MEDIAN_REL_ERROR
        assert v.sum() / tissue.sum() >= MIN_TISSUE_COVERAGE
        # the disparity is the one fB / z was taken from
        np.testing.assert_allclose(res.depth[v], rect.fB / res.disparity[v], rtol=1e-5)


def test_lr_check_and_range_remove_pixels(tool_scene):
    rect, frames = tool_scene
    left, right, z_gt, tissue = frames[0]
    full = SGBMDepth(rect.fB).estimate(left, right)
    off = SGBMDepth(rect.fB, DepthConfig(lr_check="off", wls=False)).estimate(left, right)
    assert off.valid.sum() > full.valid.sum()  # the check rejects pixels (left border, tool occlusions)
    near = SGBMDepth(rect.fB, DepthConfig(min_depth=0.03, max_depth=0.055)).estimate(left, right)
    assert near.valid.any() and near.depth[near.valid].max() <= 0.055
    internal = SGBMDepth(rect.fB, DepthConfig(lr_check="internal")).estimate(left, right, tissue)
    assert internal.valid.sum() / tissue.sum() > 0.8


def test_textureless_pair_is_invalid_not_a_crash():
    est = SGBMDepth(1.14)
    grey = np.full((64, 80, 3), 0.5, np.float32)
    res = est.estimate(grey, grey)
    assert res.coverage < 0.05


def test_disparity_range_and_bad_input():
    assert disparity_range(1.1425, 0.03, 0.20) == (5, 48)
    d0, n = disparity_range(2.9, 0.03, 0.20)
    assert d0 == 14 and n % 16 == 0 and d0 + n - 1 >= 2.9 / 0.03
    with pytest.raises(InputError, match="fB"):
        SGBMDepth(0.0)
    with pytest.raises(ConfigError, match="block_size"):
        SGBMDepth(1.0, DepthConfig(block_size=4))
    with pytest.raises(ConfigError, match="lr_check"):
        SGBMDepth(1.0, DepthConfig(lr_check="yes"))
    est = SGBMDepth(1.0)
    with pytest.raises(InputError, match="differ in size"):
        est.estimate(np.zeros((20, 30, 3), np.float32), np.zeros((20, 32, 3), np.float32))
    with pytest.raises(InputError, match="mask must have shape"):
        est.estimate(np.zeros((20, 30, 3), np.float32), np.zeros((20, 30, 3), np.float32), np.ones((5, 5), bool))


class _Maps:
    """In-memory :class:`t2m.frontend.depth.DepthMaps` (the file reader is tested in tests/io)."""

    def __init__(self, maps):
        self.maps = maps

    def read(self, index):
        return self.maps[index]

    def path(self, index):
        return f"maps/{index:06d}"


def test_precomputed_applies_range_mask_and_disparity():
    z = np.full((12, 16), 0.08, np.float32)
    z[0, 0], z[0, 1], z[0, 2] = 0.0, 0.01, 0.5  # invalid, below and above the default 3-20 cm range
    est = make_estimator(DepthConfig(), fB=1.2, precomputed=_Maps({3: z}))
    assert isinstance(est, PrecomputedDepth)
    mask = np.ones_like(z, bool)
    mask[5, 5] = False
    r = est.load(3, shape=z.shape, mask=mask)
    assert not r.valid[0, :3].any() and not r.valid[5, 5] and r.valid.sum() == z.size - 4
    np.testing.assert_array_equal(r.depth[r.valid], z[r.valid])
    assert r.disparity[1, 1] == pytest.approx(1.2 / 0.08) and r.disparity[0, 0] == 0
    assert (PrecomputedDepth(_Maps({3: z})).load(3).disparity == 0).all()  # no fB: no disparity
    with pytest.raises(InputError, match="maps/000003: depth map is 16x12 but the frames are 20x12"):
        est.load(3, shape=(12, 20))
    with pytest.raises(InputError, match="frame index"):
        est.estimate(np.zeros((12, 16, 3), np.float32), np.zeros((12, 16, 3), np.float32))


def test_depth_stage_on_a_workspace(tmp_path: Path, capsys):
    cfg = SynthConfig(width=160, height=128, frames=2, deform="tool", distort=True, pngs=True, seed=4)
    write_sequence(cfg, tmp_path / "seq", progress=False)
    ws = tmp_path / "ws"
    # missing inputs: the file and the stage that writes it
    assert cli_main.main(["depth", str(ws)]) == 2
    assert "rectify" in capsys.readouterr().err
    ws.mkdir()
    assert cli_main.main(["depth", str(ws)]) == 2
    err = capsys.readouterr().err
    assert f"{ws}/rectification.json not found: run `t2m rectify DATA --out {ws}` first" in err
    assert cli_main.main(["rectify", str(tmp_path / "seq"), "--out", str(ws), "-q"]) == 0
    out = capsys.readouterr().out
    assert "baseline 5.000 mm" in out and "vertical offset" in out
    assert (ws / "rectification.json").is_file() and (ws / "config.yaml").is_file()
    assert cli_main.main(["depth", str(ws), "-q"]) == 0
    out = capsys.readouterr().out
    assert "coverage" in out
    for i in range(2):
        z = np.load(ws / "depth" / f"{i:06d}.npy")
        assert z.dtype == np.float32 and z.shape == (128, 160) and (z > 0).mean() > 0.5
    # precomputed maps of the wrong size: one line naming the file
    (tmp_path / "pre").mkdir()
    np.save(tmp_path / "pre" / "000000.npy", np.full((10, 10), 0.05, np.float32))
    assert cli_main.main(["depth", str(ws), "--precomputed", str(tmp_path / "pre"), "-q"]) == 2
    assert "000000.npy: depth map is 10x10 but the frames are 160x128" in capsys.readouterr().err
    _ = dataclasses  # noqa: F841


def test_identical_and_swapped_views_are_detected_and_skipped(tool_scene, caplog):
    # Issue 16.13: a degenerate pair gave ~20 % spurious depths and no warning.
    from t2m.frontend.depth import stereo_pair_check
    from t2m.geometry.rig import Frame
    from t2m.imageops import to_uint8

    rect, frames = tool_scene
    est = SGBMDepth.from_rectifier(rect)
    D = sum(est.disparity_range)
    grey = lambda a: to_uint8(a.mean(axis=2), "opencv")  # noqa: E731
    for left, right, _, tissue in frames:
        assert stereo_pair_check(grey(left), grey(right), D) is None  # a real pair passes
        assert stereo_pair_check(grey(left), grey(left), D) == "identical"
        assert stereo_pair_check(grey(right), grey(left), D) == "swapped"
    left, right, _, tissue = frames[0]
    with caplog.at_level("WARNING", logger="t2m.frontend.depth"):
        same = est.estimate_frame(Frame(index=7, left=left, right=left.copy(), mask=tissue, timestamp=7.0))
        swapped = est.estimate(right, left, tissue)
    assert not same.valid.any() and not swapped.valid.any() and same.depth.shape == left.shape[:2]
    messages = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("frame 7: the left and right views are identical") and "depth skipped" in m
               for m in messages), messages
    assert any("look swapped" in m for m in messages), messages
    off = SGBMDepth.from_rectifier(rect, DepthConfig(pair_check=False)).estimate(left, left.copy(), tissue)
    assert off.valid.any()  # the check can be turned off (and what it prevents: spurious depths)


@pytest.mark.parametrize("baseline_m", [5000.0, 50.0])
def test_an_absurd_baseline_is_refused_not_an_oom_or_a_hang(baseline_m):
    # Issue 16.2: 5 km ran out of memory, 50 m hung in SGBM.
    fB = 500.0 * baseline_m
    with pytest.raises(InputError, match=r"beyond the image width \(640 px\).*baseline in millimetres"):
        disparity_range(fB, 0.03, 0.20, width=640)
    with pytest.raises(InputError, match=r"beyond the largest image side \(8192 px\)"):
        SGBMDepth(fB)


def test_the_disparity_search_stops_at_the_image_width():
    # 60 mm at f = 500 px: depths from 3 cm need 1000 px of disparity, more than 640 px exist
    assert disparity_range(30.0, 0.03, 0.20) == (150, 864)
    d0, n = disparity_range(30.0, 0.03, 0.20, width=640)
    assert d0 == 150 and n % 16 == 0 and d0 + n - 16 < 640 <= d0 + n
    est = SGBMDepth(30.0)  # no width: checked on the first pair
    with pytest.raises(InputError, match=r"beyond the image width \(100 px\)"):
        est.estimate(np.zeros((20, 100, 3), np.float32), np.zeros((20, 100, 3), np.float32))
