"""The Trajectory value type: frames + poses + camera, conversions and the TUM round trip."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.geometry.se3 import make_pose, se3_inverse, so3_exp
from t2m.geometry.trajectory import Trajectory, frames_from_stamps
from t2m.io.trajectory import load_trajectory, read_tum, save_trajectory


def _poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([make_pose(so3_exp(rng.normal(scale=0.3, size=3)), rng.normal(scale=0.05, size=3))
                     for _ in range(n)])


def _T_rect_raw() -> np.ndarray:
    return make_pose(so3_exp(np.array([0.01, -0.02, 0.005])), np.zeros(3))


def test_raw_rect_round_trip_is_the_rectifier_rotation():
    T_rr = _T_rect_raw()
    raw = Trajectory(np.arange(5), _poses(5), "raw")
    rect = raw.to("rect", T_rr)
    assert rect.camera == "rect" and np.array_equal(rect.frames, raw.frames)
    # same optical centres: the rectified camera only turns
    np.testing.assert_allclose(rect.T_w_c[:, :3, 3], raw.T_w_c[:, :3, 3], atol=1e-15)
    np.testing.assert_allclose(rect.to("raw", T_rr).T_w_c, raw.T_w_c, atol=1e-14)
    # rectified-camera points map to the same world points as the raw-camera points they are
    p_raw = np.array([0.01, 0.02, 0.05, 1.0])
    np.testing.assert_allclose(rect.T_w_c[2] @ (T_rr @ p_raw), raw.T_w_c[2] @ p_raw, atol=1e-14)
    assert raw.to("raw", T_rr) is raw


def test_an_explicit_inverse_is_used_bit_for_bit():
    T_rr = _T_rect_raw()
    raw = Trajectory(np.arange(3), _poses(3), "raw")
    inv = se3_inverse(T_rr)
    assert np.array_equal(raw.to("rect", T_rr, inv).T_w_c, raw.T_w_c @ inv)


def test_pose_head_and_from_poses():
    T = _poses(4)
    traj = Trajectory.from_poses({7: T[1], 3: T[0], 9: T[2]}, "rect")
    assert traj.frames.tolist() == [3, 7, 9] and np.array_equal(traj.pose(7), T[1])
    assert len(traj.head(2)) == 2 and traj.head(2).frames.tolist() == [3, 7]
    with pytest.raises(InputError, match="no pose for frame 4"):
        traj.pose(4)
    assert len(Trajectory.from_poses({})) == 0


@pytest.mark.parametrize("bad, match", [
    (dict(frames=[0, 1], T_w_c=np.zeros((3, 4, 4))), "N = 2"),
    (dict(frames=[1, 1], T_w_c=np.zeros((2, 4, 4)) + np.eye(4)), "strictly increasing"),
    (dict(frames=[0], T_w_c=np.eye(4)[None], camera="left"), "camera must be one of"),
])
def test_bad_trajectories_are_refused(bad, match):
    with pytest.raises(InputError, match=match):
        Trajectory(**bad)


def test_stamps_must_be_frame_indices():
    assert frames_from_stamps(np.array([0.0, 1.0, 2.0000000001])).tolist() == [0, 1, 2]
    with pytest.raises(InputError, match="frame indices"):
        frames_from_stamps(np.array([0.0, 0.5]))


def test_tum_round_trip_and_only_raw_trajectories_are_written(tmp_path):
    traj = Trajectory(np.array([0, 2, 5]), _poses(3), "raw")
    save_trajectory(tmp_path / "t.tum", traj)
    back = load_trajectory(tmp_path / "t.tum")
    assert back.camera == "raw" and back.frames.tolist() == [0, 2, 5]
    np.testing.assert_allclose(back.T_w_c, traj.T_w_c, atol=1e-12)
    ts, _ = read_tum(tmp_path / "t.tum")
    assert ts.tolist() == [0.0, 2.0, 5.0]
    with pytest.raises(InputError, match="raw left camera"):
        save_trajectory(tmp_path / "r.tum", traj.to("rect", _T_rect_raw()))
    assert not (tmp_path / "r.tum").exists()
