"""TUM/KITTI trajectories: exact round trips, evo reads our files, malformed lines name file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from t2m.errors import InputError, TrajectoryError
from t2m.io.trajectory import read_kitti, read_trajectory, read_tum, write_kitti, write_tum

POSE_TOL = 1e-12  # on the manifold: rotation angle (rad) and translation (m)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = Rotation.random(n, random_state=rng).as_matrix()
    T[:, :3, 3] = rng.normal(scale=0.05, size=(n, 3))
    # include the quaternion sign edge: a rotation by ~pi
    T[0, :3, :3] = Rotation.from_rotvec([0.0, np.pi - 1e-9, 0.0]).as_matrix()
    return T


def manifold_error(A: np.ndarray, B: np.ndarray) -> tuple[float, float]:
    """max rotation angle of A^-1 B (rad) and max translation difference (m)."""
    dR = np.einsum("nji,njk->nik", A[:, :3, :3], B[:, :3, :3])
    angle = np.abs(Rotation.from_matrix(dR).magnitude()).max()
    return float(angle), float(np.abs(A[:, :3, 3] - B[:, :3, 3]).max())


def test_tum_round_trip_on_the_manifold(tmp_path: Path):
    T = random_poses(50)
    ts = np.linspace(0.0, 4.9, 50) + 1e9  # large, seconds-like stamps keep full precision
    write_tum(tmp_path / "t.tum", T, ts)
    ts2, T2 = read_tum(tmp_path / "t.tum")
    np.testing.assert_array_equal(ts2, ts)
    assert max(manifold_error(T, T2)) < POSE_TOL
    assert T2.dtype == np.float64 and T2.shape == (50, 4, 4)
    np.testing.assert_array_equal(T2[:, 3], np.tile([0.0, 0, 0, 1], (50, 1)))


def test_tum_default_timestamps_are_frame_indices(tmp_path: Path):
    write_tum(tmp_path / "t.tum", random_poses(3))
    ts, _ = read_tum(tmp_path / "t.tum")
    np.testing.assert_array_equal(ts, [0.0, 1.0, 2.0])


def test_tum_written_quaternion_is_xyzw_with_w_nonnegative(tmp_path: Path):
    T = np.eye(4)[None].repeat(2, 0)
    T[1, :3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.5]).as_matrix()  # about z: q = (0, 0, sin .25, cos .25)
    write_tum(tmp_path / "t.tum", T)
    rows = [ln.split() for ln in (tmp_path / "t.tum").read_text().splitlines() if not ln.startswith("#")]
    np.testing.assert_allclose([float(v) for v in rows[1][4:]], [0, 0, np.sin(0.25), np.cos(0.25)], atol=1e-15)
    np.testing.assert_array_equal([float(v) for v in rows[0][4:]], [0, 0, 0, 1])


def test_evo_reads_our_tum_file(tmp_path: Path):
    from evo.tools import file_interface

    T = random_poses(20, seed=1)
    write_tum(tmp_path / "t.tum", T)
    traj = file_interface.read_tum_trajectory_file(str(tmp_path / "t.tum"))
    assert traj.num_poses == 20
    np.testing.assert_array_equal(traj.timestamps, np.arange(20.0))
    assert max(manifold_error(T, np.array(traj.poses_se3))) < POSE_TOL


def test_we_read_evos_tum_file(tmp_path: Path):
    from evo.core.trajectory import PoseTrajectory3D
    from evo.tools import file_interface

    T = random_poses(10, seed=2)
    file_interface.write_tum_trajectory_file(str(tmp_path / "evo.tum"),
                                             PoseTrajectory3D(poses_se3=list(T), timestamps=np.arange(10.0)))
    _, T2 = read_tum(tmp_path / "evo.tum")
    # evo writes with limited digits; agree to that precision
    assert max(manifold_error(T, T2)) < 1e-6


def test_kitti_round_trip_and_evo(tmp_path: Path):
    from evo.tools import file_interface

    T = random_poses(30, seed=3)
    write_kitti(tmp_path / "k.txt", T)
    T2 = read_kitti(tmp_path / "k.txt")
    np.testing.assert_array_equal(T2, T)  # repr is exact and there is no conversion
    traj = file_interface.read_kitti_poses_file(str(tmp_path / "k.txt"))
    np.testing.assert_array_equal(np.array(traj.poses_se3), T)
    ts, T3 = read_trajectory(tmp_path / "k.txt")
    np.testing.assert_array_equal(ts, np.arange(30.0))
    np.testing.assert_array_equal(T3, T)


def test_comments_and_blank_lines_are_skipped(tmp_path: Path):
    p = tmp_path / "gt.txt"
    p.write_text("# frame tx ty tz qx qy qz qw\n\n0 1 2 3 0 0 0 1\n   \n# middle\n5 0 0 0 0 0 1 0\n")
    ts, T = read_tum(p)
    np.testing.assert_array_equal(ts, [0.0, 5.0])
    np.testing.assert_array_equal(T[0, :3, 3], [1, 2, 3])
    np.testing.assert_allclose(T[1, :3, :3], np.diag([-1.0, -1.0, 1.0]), atol=1e-15)  # pi about z


@pytest.mark.parametrize(
    "line, expected",
    [
        ("0 1 2 3 0 0 0", "line 3: expected 8 columns (timestamp tx ty tz qx qy qz qw), got 7"),
        ("0 1 2 3 0 0 0 1 9", "line 3: expected 8 columns"),
        ("0 1 two 3 0 0 0 1", "line 3: not a number: 'two'"),
        ("0 1 2 3 0 0 0 0", "line 3: zero quaternion"),
        ("0 1 2 3 0 0 0 2", "line 3: quaternion is not unit (norm 2)"),
        ("0 1 2 inf 0 0 0 1", "line 3: non-finite value"),
    ],
)
def test_tum_malformed_line_names_file_and_line(tmp_path: Path, line, expected):
    p = tmp_path / "groundtruth.txt"
    p.write_text(f"# header\n0 0 0 0 0 0 0 1\n{line}\n1 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError) as exc:
        read_tum(p)
    assert str(exc.value) == f"{p}: {expected}" or str(exc.value).startswith(f"{p}: {expected}")


def test_kitti_malformed(tmp_path: Path):
    p = tmp_path / "k.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"k\.txt: line 2: expected 12 columns"):
        read_kitti(p)
    p.write_text("2 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(TrajectoryError, match=r"k\.txt: line 1: the 3x3 block is not a rotation"):
        read_kitti(p)


def test_empty_and_missing_files(tmp_path: Path):
    p = tmp_path / "e.tum"
    p.write_text("# nothing\n\n")
    with pytest.raises(TrajectoryError, match=r"e\.tum: no poses"):
        read_tum(p)
    with pytest.raises(TrajectoryError, match="not found"):
        read_tum(tmp_path / "missing.tum")
    with pytest.raises(TrajectoryError, match=r"line 1: expected 8 columns \(TUM\) or 12 \(KITTI\), got 3"):
        (tmp_path / "x.txt").write_text("1 2 3\n")
        read_trajectory(tmp_path / "x.txt")


def test_writers_check_their_input(tmp_path: Path):
    with pytest.raises(InputError, match=r"shape \(N, 4, 4\)"):
        write_tum(tmp_path / "t.tum", np.zeros((3, 3, 3)))
    bad = np.tile(np.eye(4), (2, 1, 1))
    bad[1, :3, :3] *= 2.0
    with pytest.raises(InputError, match=r"T_w_c\[1\] rotation is not a rotation"):
        write_kitti(tmp_path / "k.txt", bad)
    with pytest.raises(InputError, match=r"timestamps must have shape \(2,\)"):
        write_tum(tmp_path / "t.tum", np.tile(np.eye(4), (2, 1, 1)), timestamps=[0.0])
    assert not (tmp_path / "t.tum").exists() and not (tmp_path / "k.txt").exists()


def test_pose_prior_is_strict_about_frames(tmp_path):
    from t2m.errors import TrajectoryError
    from t2m.io.trajectory import read_pose_prior, write_tum

    T = np.tile(np.eye(4), (5, 1, 1))
    p = tmp_path / "prior.txt"
    write_tum(p, T)
    assert sorted(read_pose_prior(p, range(5), 5)) == [0, 1, 2, 3, 4]
    with pytest.raises(TrajectoryError, match=r"prior.txt: .*processed frame\(s\) have none \(first: 5\)"):
        read_pose_prior(p, range(7), 7)  # fewer poses than frames
    with pytest.raises(TrajectoryError, match="unknown frames"):
        read_pose_prior(p, range(3), 3)  # ids 3, 4 do not exist
    write_tum(p, T, timestamps=np.array([0, 0.5, 1, 2, 3]))
    with pytest.raises(TrajectoryError, match="frame index"):
        read_pose_prior(p, range(5), 5)
    p.write_text("0 0 0 0 0 0 0 1\n1 nan 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match="non-finite"):
        read_pose_prior(p, range(2), 2)


def test_pose_prior_messages_show_plain_numbers(tmp_path):
    # Issue 16.17: ids were shown as np.float64(2.5), and 1e30 called "non-integer" (an int64 overflow).
    from t2m.errors import TrajectoryError
    from t2m.io.trajectory import read_pose_prior

    p = tmp_path / "prior.txt"
    p.write_text("0 0 0 0 0 0 0 1\n2.5 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"prior.txt: the first column must be the frame index; got non-integer "
                                              r"values such as 2.5$"):
        read_pose_prior(p, range(2), 5)
    p.write_text("0 0 0 0 0 0 0 1\n1e30 0 0 0 0 0 0 1\n")
    with pytest.raises(TrajectoryError, match=r"prior.txt: 1 pose\(s\) for unknown frames \(e.g. 1e\+30\); "
                                              r"the sequence has frames 0..4$"):
        read_pose_prior(p, range(2), 5)
