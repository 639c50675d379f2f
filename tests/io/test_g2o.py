"""``posegraph.g2o``: write → read round trip, plain GTSAM reads it, missing and malformed files."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from t2m.errors import InputError
from t2m.frontend.posegraph import PoseGraph
from t2m.geometry.se3 import se3_exp, se3_log
from t2m.io.g2o import read_g2o, write_g2o


def step_pose(k: int) -> np.ndarray:
    return se3_exp(np.r_[0.001, 0.0002 * k, -0.0003, 0.002, -0.001, 0.003])


def test_g2o_round_trip(tmp_path):
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, step_pose(1))
    cov = np.diag([1e-8, 2e-8, 3e-8, 1e-6, 2e-6, 3e-6])
    cov[0, 4] = cov[4, 0] = 5e-8
    g.add_odometry(0, 1, step_pose(1), cov)
    g.add_frame(2, step_pose(1))
    g.add_static(1, 2)
    g.add_prior(2, step_pose(1), np.r_[[1e-3] * 3, [1e-2] * 3])
    g.update()
    path = tmp_path / "posegraph.g2o"
    write_g2o(path, g)
    back = read_g2o(path)
    assert sorted(back.poses) == [0, 1, 2]
    for i, T in back.poses.items():
        np.testing.assert_allclose(T, g.estimate(i), atol=1e-12)
    kinds = [e[0] for e in back.edges]
    assert kinds == ["odometry", "static"]
    odo = back.edges[0]
    np.testing.assert_allclose(odo[3], step_pose(1), atol=1e-12)
    # the stored information is the inverse of the covariance actually used (floored)
    used = cov + np.diag(np.r_[[1e-5] * 3, [1e-4] * 3] ** 2)
    np.testing.assert_allclose(odo[4], np.linalg.inv(used), rtol=1e-9)
    assert odo[5] == "huber" and [p[0] for p in back.priors] == ["anchor", "prior"]
    # plain GTSAM reads the same file (comment lines skipped)
    graph, values = gtsam.readG2o(str(path), True)
    assert values.size() == 3 and graph.size() >= 2
    np.testing.assert_allclose(values.atPose3(1).matrix(), g.estimate(1), atol=1e-12)
    with pytest.raises(InputError, match="not found"):
        read_g2o(tmp_path / "missing.g2o")
    (tmp_path / "bad.g2o").write_text("VERTEX_SE3:QUAT 0 1 2\n")
    with pytest.raises(InputError, match="bad.g2o:1"):
        read_g2o(tmp_path / "bad.g2o")
    # (the specific InputErrors inside the loop are ValueErrors too: they surface as "malformed line")
    (tmp_path / "bad.g2o").write_text("EDGE_SE3:QUAT 0 1 0 0 0 0 0 0 1 1 2\n")
    with pytest.raises(InputError, match="bad.g2o:1: malformed line"):
        read_g2o(tmp_path / "bad.g2o")
    (tmp_path / "bad.g2o").write_text("# a comment\nVERTEX_XY 0 1 2\n")
    with pytest.raises(InputError, match="bad.g2o:2: malformed line"):
        read_g2o(tmp_path / "bad.g2o")


def test_g2o_fixes_the_gauge_and_carries_the_priors(tmp_path):
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, step_pose(1))
    g.add_odometry(0, 1, step_pose(1), np.diag([1e-8] * 3 + [1e-6] * 3))
    g.add_prior(1, step_pose(1), np.r_[[1e-3] * 3, [1e-2] * 3])
    g.update()
    path = tmp_path / "posegraph.g2o"
    write_g2o(path, g)
    lines = path.read_text().splitlines()
    assert "FIX 0" in lines and "PARAMS_SE3OFFSET 0 0 0 0 0 0 0 1" in lines
    priors = [ln.split() for ln in lines if ln.startswith("EDGE_SE3_PRIOR")]
    assert [p[1] for p in priors] == ["0", "1"]  # the anchor of frame 0 and the prior of frame 1
    assert len(priors[1]) == 3 + 7 + 21
    np.testing.assert_allclose(np.array(priors[1][3:6], float), step_pose(1)[:3, 3], atol=1e-15)
    back = read_g2o(path)
    assert [p[0] for p in back.priors] == ["anchor", "prior"]  # once each, not again from EDGE_SE3_PRIOR
    foreign = tmp_path / "foreign.g2o"
    foreign.write_text("\n".join(ln for ln in lines if not ln.startswith("#")) + "\n")
    assert [(p[0], p[1]) for p in read_g2o(foreign).priors] == [("prior", 0), ("prior", 1)]
    graph, values = gtsam.readG2o(str(path), True)  # GTSAM skips the records it does not know
    assert values.size() == 2 and graph.size() >= 1


def test_foreign_g2o_edges_read_as_between(tmp_path):
    T = step_pose(1)
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, T)
    g.add_odometry(0, 1, T, np.eye(6) * 1e-6)
    g.update()
    path = tmp_path / "plain.g2o"
    write_g2o(path, g)
    plain = "\n".join(line for line in path.read_text().splitlines() if not line.startswith("#")) + "\n"
    path.write_text(plain)  # what g2o itself would write: no '# t2m' lines
    back = read_g2o(path)
    assert [e[0] for e in back.edges] == ["between"] and back.edges[0][5] == "none"
    assert [(p[0], p[1]) for p in back.priors] == [("prior", 0)]  # the anchor, as EDGE_SE3_PRIOR tells g2o


def _g2o_edge_chi2(line: str, poses: dict[int, np.ndarray]) -> float:
    """chi² of an EDGE_SE3:QUAT line as g2o computes it (EdgeSE3::computeError: the error of
    delta = Z⁻¹ X_i⁻¹ X_j is toVectorMQT(delta) = [t, q_xyz], q normalised with w >= 0)."""
    from t2m.geometry.se3 import matrix_to_quat_wxyz, quat_wxyz_to_matrix

    v = line.split()
    i, j = int(v[1]), int(v[2])
    x, y, z, qx, qy, qz, qw = (float(a) for a in v[3:10])
    Z = np.eye(4)
    Z[:3, :3], Z[:3, 3] = quat_wxyz_to_matrix(np.array([qw, qx, qy, qz])), [x, y, z]
    omega = np.zeros((6, 6))
    omega[np.triu_indices(6)] = [float(a) for a in v[10:]]
    omega = omega + np.triu(omega, 1).T
    delta = np.linalg.inv(Z) @ np.linalg.inv(poses[i]) @ poses[j]
    q = matrix_to_quat_wxyz(delta[:3, :3])
    q = q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
    e = np.r_[delta[:3, 3], q[1:]]
    return float(e @ omega @ e)


def test_g2o_chi2_equals_gtsam_chi2(tmp_path):
    """The information is written so that g2o's chi² of an edge equals GTSAM's (not 4x less)."""
    from t2m.frontend.posegraph import to_gtsam_cov

    Z = step_pose(1)
    delta = se3_exp(np.r_[1e-5, -2e-5, 1e-5, 2e-3, -1e-3, 1.5e-3])  # mostly a rotation error
    X1 = Z @ delta
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, X1)  # not optimised: the file's vertex 1 is X1, off the measurement by delta
    cov = np.diag([4e-8, 9e-8, 1e-8, 1e-6, 4e-6, 2e-6])
    cov[1, 3] = cov[3, 1] = 5e-8
    g.add_odometry(0, 1, Z, cov)
    path = tmp_path / "posegraph.g2o"
    write_g2o(path, g)
    (used,) = [r.cov for r in g.factor_records() if len(r.keys) == 2]
    factor = gtsam.BetweenFactorPose3(0, 1, gtsam.Pose3(Z), gtsam.noiseModel.Gaussian.Covariance(to_gtsam_cov(used)))
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(np.eye(4)))
    values.insert(1, gtsam.Pose3(X1))
    chi2_gtsam = 2.0 * factor.error(values)
    (edge,) = [ln for ln in path.read_text().splitlines() if ln.startswith("EDGE_SE3:QUAT")]
    chi2_g2o = _g2o_edge_chi2(edge, {0: np.eye(4), 1: X1})
    assert chi2_gtsam > 1.0
    np.testing.assert_allclose(chi2_g2o, chi2_gtsam, rtol=1e-3)
    # t2m's reader gives back the information of the [rho, phi] error (GTSAM's), so its chi² is GTSAM's too
    info = read_g2o(path).edges[0][4]
    np.testing.assert_allclose(info, np.linalg.inv(used), rtol=1e-9)
    e = se3_log(np.linalg.inv(Z) @ X1)
    np.testing.assert_allclose(e @ info @ e, chi2_gtsam, rtol=1e-3)


def test_files_written_before_the_g2o_convention_read_unscaled(tmp_path):
    g = PoseGraph()
    g.add_frame(0, np.eye(4))
    g.add_frame(1, step_pose(1))
    g.add_odometry(0, 1, step_pose(1), np.eye(6) * 1e-6)
    path = tmp_path / "new.g2o"
    write_g2o(path, g)
    new = read_g2o(path).edges[0][4]
    old_text = "\n".join(ln for ln in path.read_text().splitlines() if not ln.startswith("# t2m information"))
    lines = old_text.splitlines()
    for k, ln in enumerate(lines):  # what the old writer wrote: GTSAM's information, unscaled
        if ln.startswith("EDGE_SE3:QUAT"):
            v = ln.split()
            u = np.array([float(a) for a in v[10:]])
            full = np.zeros((6, 6))
            full[np.triu_indices(6)] = u
            full = full + np.triu(full, 1).T
            full = full / np.outer([1, 1, 1, 2, 2, 2], [1, 1, 1, 2, 2, 2])
            lines[k] = " ".join(v[:10] + [f"{a:.17g}" for a in full[np.triu_indices(6)]])
    (tmp_path / "old.g2o").write_text("\n".join(lines) + "\n")
    np.testing.assert_allclose(read_g2o(tmp_path / "old.g2o").edges[0][4], new, rtol=1e-12)
