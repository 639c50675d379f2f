"""Pose-prior noise: reproducible, first frame clean, the documented distributions, stationary frames frozen."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.eval.noise import NOISE_LEVELS, noise_spec, perturb_poses
from t2m.geometry.se3 import se3_exp, so3_log

N_STAT = 4000  # frames for the statistics tests
REL_TOL = 0.05  # tolerance on a spread estimated from N_STAT samples (~5 standard errors)


def moving_trajectory(n, seed=0):
    """Every frame moves by ~1 mm and ~0.5 deg: no frame is stationary or a pure rotation."""
    rng = np.random.default_rng(seed)
    T = [se3_exp(np.array([0.01, 0.02, 0.05, 0.1, -0.2, 0.3]))]
    for _ in range(n - 1):
        step = np.r_[rng.normal(scale=1e-3, size=3) + [1e-3, 0, 0], rng.normal(scale=0.01, size=3)]
        T.append(T[-1] @ se3_exp(step))
    return np.stack(T)


def noise_of(noisy, clean):
    dt = noisy[:, :3, 3] - clean[:, :3, 3]
    phi = so3_log(np.einsum("nij,nkj->nik", noisy[:, :3, :3], clean[:, :3, :3]))  # left-multiplied noise
    return dt, phi


def test_same_seed_same_poses_first_frame_clean():
    T = moving_trajectory(50)
    a, _ = perturb_poses(T, "heavy", seed=7)
    b, _ = perturb_poses(T, "heavy", seed=7)
    c, _ = perturb_poses(T, "heavy", seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a[1:], c[1:])
    np.testing.assert_array_equal(a[0], T[0])
    assert np.all(np.linalg.norm(a[1:, :3, 3] - T[1:, :3, 3], axis=1) > 0)
    # still rigid motions
    R = a[:, :3, :3]
    assert np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max() < 1e-12
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


@pytest.mark.parametrize("level", ["light", "heavy"])
def test_uniform_model_statistics(level):
    spec = NOISE_LEVELS[level]
    T = moving_trajectory(N_STAT, seed=1)
    noisy, info = perturb_poses(T, level, seed=3)
    assert not info["stationary"].any() and not info["pure_rotation"].any()
    dt, phi = noise_of(noisy[1:], T[1:])
    a = 2.0 * spec.sigma_t  # per-axis half-range
    assert np.abs(dt).max() <= a + 1e-15
    assert np.abs(dt).max() > 0.99 * a  # the range is used
    np.testing.assert_allclose(dt.mean(axis=0), 0.0, atol=5 * a / np.sqrt(3 * N_STAT))
    np.testing.assert_allclose(dt.std(axis=0), a / np.sqrt(3.0), rtol=REL_TOL)  # uniform: std = a / sqrt(3)
    b = np.radians(1.8 * spec.sigma_r_deg)
    angle = np.linalg.norm(phi, axis=1)
    assert angle.max() <= b + 1e-12
    assert np.mean(angle) == pytest.approx(b / 2, rel=REL_TOL)  # |theta| uniform on [0, b]
    np.testing.assert_allclose(phi.mean(axis=0), 0.0, atol=5 * b / np.sqrt(3 * N_STAT))
    # axis uniform on the sphere: E[phi_k^2] = E[theta^2] / 3 = b^2 / 9 per component
    np.testing.assert_allclose((phi ** 2).mean(axis=0), b ** 2 / 9, rtol=2 * REL_TOL)
    np.testing.assert_allclose(info["trans_err_m"][1:], np.linalg.norm(dt, axis=1), atol=1e-15)


def test_gaussian_model_statistics():
    spec = noise_spec("heavy", "gaussian")
    T = moving_trajectory(N_STAT, seed=2)
    noisy, _ = perturb_poses(T, spec, seed=4)
    dt, phi = noise_of(noisy[1:], T[1:])
    np.testing.assert_allclose(dt.mean(axis=0), 0.0, atol=5 * spec.sigma_t / np.sqrt(N_STAT))
    np.testing.assert_allclose(dt.std(axis=0), spec.sigma_t, rtol=REL_TOL)
    np.testing.assert_allclose(phi.std(axis=0), np.radians(spec.sigma_r_deg), rtol=REL_TOL)
    np.testing.assert_array_equal(noisy[0], T[0])


def test_stationary_frames_repeat_the_previous_noisy_pose_and_pure_rotations_keep_translation():
    T = moving_trajectory(12, seed=5)
    T[4] = T[3]  # stationary run 3 -> 4 -> 5
    T[5] = T[3] @ se3_exp(np.array([1e-5, 0, 0, 0, 0, 1e-4]))  # below 5e-5 m and 0.02 deg
    T[8] = T[7] @ se3_exp(np.array([0, 0, 0, 0.01, 0, 0]))  # pure rotation of 0.57 deg
    noisy, info = perturb_poses(T, "heavy", seed=0)
    assert list(np.flatnonzero(info["stationary"])) == [4, 5]
    assert list(np.flatnonzero(info["pure_rotation"])) == [8]
    np.testing.assert_array_equal(noisy[4], noisy[3])
    np.testing.assert_array_equal(noisy[5], noisy[3])
    np.testing.assert_array_equal(noisy[8, :3, 3], noisy[7, :3, 3])
    assert not np.allclose(noisy[8, :3, :3], T[8, :3, :3])
    assert not np.allclose(noisy[6], noisy[5])
    # the freeze can be switched off: then every frame gets fresh noise
    off, info_off = perturb_poses(T, noise_spec("heavy", freeze_stationary=False, lock_pure_rotation=False), seed=0)
    assert not info_off["stationary"].any() and not np.allclose(off[4], off[3])


def test_bad_input():
    with pytest.raises(InputError, match="noise level"):
        perturb_poses(np.tile(np.eye(4), (3, 1, 1)), "medium")
    with pytest.raises(InputError, match="noise model"):
        perturb_poses(np.tile(np.eye(4), (3, 1, 1)), "light", model="laplace")
    with pytest.raises(InputError, match=r"\(N, 4, 4\)"):
        perturb_poses(np.eye(4), "light")
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[1, 0, 3] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        perturb_poses(bad, "light")
    with pytest.raises(InputError, match="sigma_t"):
        noise_spec("light", sigma_t=-1.0)
