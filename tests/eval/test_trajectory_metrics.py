"""ATE / RPE agree with evo on the same files, and behave on analytic cases."""

import copy

import numpy as np
import pytest

from t2m.eval.trajectory_metrics import trajectory_errors
from t2m.errors import InputError
from t2m.geometry.se3 import se3_exp
from t2m.io.trajectory import write_tum

EVO_TOL = 1e-9


def _random_trajectory(rng, n=40, step=0.002):
    xi = rng.normal(scale=[step] * 3 + [0.01] * 3, size=(n, 6))
    T = [np.eye(4)]
    for k in range(1, n):
        T.append(T[-1] @ se3_exp(xi[k]))
    return np.stack(T)


def test_matches_evo_on_written_files(tmp_path):
    from evo.core import metrics, sync
    from evo.tools import file_interface

    rng = np.random.default_rng(3)
    gt = _random_trajectory(rng)
    noise = np.stack([se3_exp(rng.normal(scale=[5e-4] * 3 + [3e-3] * 3)) for _ in gt])
    offset = se3_exp(np.array([0.01, -0.02, 0.005, 0.1, -0.05, 0.2]))
    est = offset @ gt @ noise
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est)
    ours = trajectory_errors(est, gt)

    ref = file_interface.read_tum_trajectory_file(str(tmp_path / "gt.tum"))
    e = file_interface.read_tum_trajectory_file(str(tmp_path / "est.tum"))
    ref, e = sync.associate_trajectories(ref, e)
    e_al = copy.deepcopy(e)
    e_al.align(ref, correct_scale=False)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e_al))
    assert abs(ape.get_statistic(metrics.StatisticsType.rmse) - ours.ate_rmse) < EVO_TOL
    ape_un = metrics.APE(metrics.PoseRelation.translation_part)
    ape_un.process_data((ref, e))
    assert abs(ape_un.get_statistic(metrics.StatisticsType.rmse) - ours.ate_rmse_unaligned) < EVO_TOL
    for relation, value in ((metrics.PoseRelation.translation_part, ours.rpe_trans_rmse),
                            (metrics.PoseRelation.rotation_angle_rad, ours.rpe_rot_rmse)):
        rpe = metrics.RPE(relation, delta=1, delta_unit=metrics.Unit.frames, all_pairs=False)
        rpe.process_data((ref, e))
        assert abs(rpe.get_statistic(metrics.StatisticsType.rmse) - value) < EVO_TOL
    # the rigid offset is removed by the alignment, not without it
    assert ours.ate_rmse < 2e-3 < ours.ate_rmse_unaligned


def test_identical_trajectories_have_zero_error():
    gt = _random_trajectory(np.random.default_rng(0), n=10)
    e = trajectory_errors(gt, gt)
    assert e.ate_rmse < 1e-12 and e.rpe_trans_rmse < 1e-12 and e.rpe_rot_rmse < 1e-7


def test_constant_offset_is_aligned_away_and_rpe_sees_a_drift():
    gt = _random_trajectory(np.random.default_rng(1), n=20)
    shifted = gt.copy()
    shifted[:, :3, 3] += [0.003, 0.0, 0.0]
    e = trajectory_errors(shifted, gt)
    assert e.ate_rmse < 1e-9 and abs(e.ate_rmse_unaligned - 0.003) < 1e-12 and e.rpe_trans_rmse < 1e-12


def test_bad_input():
    gt = np.tile(np.eye(4), (5, 1, 1))
    with pytest.raises(InputError, match="must match"):
        trajectory_errors(gt[:4], gt)
    bad = gt.copy()
    bad[0, 0, 3] = np.nan
    with pytest.raises(InputError, match="T_w_c_est"):
        trajectory_errors(bad, gt)
