"""The front-end chain built once (t2m.chain.FrontEnd): frames, depth, odometry, cameras at the edges."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.chain import FrontEnd
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.eval.trajectory_metrics import trajectory_errors
from t2m.frontend.depth import DepthEstimator, make_estimator
from t2m.io.sources import open_sequence
from t2m.io.trajectory import load_trajectory
from t2m.stages import run_odometry
from t2m.synthetic import write_sequence

SYNTH_CONFIG = DEFAULT_CONFIG.parent / "synthetic.yaml"


@pytest.fixture(scope="module")
def rotated_rig(tmp_path_factory) -> Path:
    """A distorted rig with a rotated right camera: rectification turns the left camera (R1 != I)."""
    out = tmp_path_factory.mktemp("chain") / "seq"
    write_sequence(SynthConfig(frames=10, width=160, height=128, seed=2, deform="breathing", motion="moving",
                               distort=True, pngs=True), out, progress=False)
    return out


class CountingDepth(DepthEstimator):
    """A user's own estimator: here SGBM underneath, counting calls."""

    def __init__(self, inner: DepthEstimator):
        self.inner, self.calls = inner, 0

    def estimate(self, left, right, mask=None):
        self.calls += 1
        return self.inner.estimate(left, right, mask)


def test_frontend_trajectory_is_raw_at_the_edge_and_rectified_inside(rotated_rig):
    cfg = load_config(SYNTH_CONFIG)
    with FrontEnd.open(rotated_rig, cfg) as fe:
        R1 = fe.rectifier.T_rect_raw[:3, :3]
        assert not np.allclose(R1, np.eye(3))  # the test needs a rectification that turns the camera
        steps = [fe.step(t) for t in range(len(fe))]
        rect, raw = fe.trajectory("rect"), fe.trajectory("raw")
        gt = fe.raw.poses
    assert rect.camera == "rect" and raw.camera == "raw" and len(raw) == 10
    assert all(s.depth.shape == (128, 160) and set(s.seconds) == {"read", "depth", "frontend"} for s in steps)
    # the odometry's own poses are rectified; the first frame sits at the raw camera of frame 0
    np.testing.assert_allclose(raw.T_w_c[0], np.eye(4), atol=1e-9)
    np.testing.assert_allclose(rect.T_w_c[0][:3, :3], R1.T, atol=1e-9)
    assert np.array_equal(steps[-1].result.T_w_c, rect.T_w_c[-1])  # the last frame's estimate is final
    # the raw trajectory is the one ground truth describes: its orientations follow the truth's
    assert trajectory_errors(raw.T_w_c, gt, align=False).ate_rmse < 2e-3
    raw_rot = max(_angle_deg(a[:3, :3].T @ b[:3, :3]) for a, b in zip(raw.T_w_c, gt))
    rect_rot = min(_angle_deg(a[:3, :3].T @ b[:3, :3]) for a, b in zip(rect.T_w_c, gt))
    assert raw_rot < 0.5 * rect_rot


def test_run_odometry_writes_what_the_frontend_gives(rotated_rig, tmp_path):
    cfg = load_config(SYNTH_CONFIG)
    r = run_odometry(rotated_rig, tmp_path / "ws", cfg)
    assert r["frames"] == 10 and sum(r["statuses"].values()) == 10
    with FrontEnd.open(rotated_rig, cfg) as fe:
        for t in range(len(fe)):
            fe.step(t)
        mine = fe.trajectory("raw")
    written = load_trajectory(tmp_path / "ws" / "odometry.tum")
    assert np.array_equal(written.frames, mine.frames)
    np.testing.assert_allclose(written.T_w_c, mine.T_w_c, atol=1e-12)  # the TUM quaternion round trip
    assert len(list((tmp_path / "ws" / "depth").glob("*.npy"))) == 10
    # the same chain re-opened from the workspace sees the same rectified frames
    with FrontEnd.from_workspace(tmp_path / "ws", cfg) as fe, open_sequence(rotated_rig) as raw:
        assert fe.size == (160, 128) and len(fe) == len(raw)
        f = fe.frame(3)
        np.testing.assert_array_equal(np.load(tmp_path / "ws" / "depth" / "000003.npy"), fe.depth(f))


def test_a_user_depth_estimator_and_a_raw_prior_plug_in(rotated_rig):
    cfg = load_config(SYNTH_CONFIG)
    with open_sequence(rotated_rig) as probe:
        gt = probe.poses
    with FrontEnd.open(rotated_rig, cfg) as ref_fe:
        est = CountingDepth(make_estimator(cfg.depth, ref_fe.rectifier.fB))
    with FrontEnd.open(rotated_rig, cfg, estimator=est) as fe:
        for t in range(len(fe)):
            fe.step(t, prior_T_w_craw=gt[t])  # priors come in raw, as groundtruth.txt holds them
        raw = fe.trajectory("raw")
    assert est.calls == 10
    # a clean raw prior keeps the raw orientation on the truth; taken as rectified it would be off by R1
    R1_deg = _angle_deg(fe.rectifier.T_rect_raw[:3, :3])
    rot_err = max(_angle_deg(a[:3, :3].T @ b[:3, :3]) for a, b in zip(raw.T_w_c, gt))
    assert R1_deg > 0.1 and rot_err < 0.5 * R1_deg


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
