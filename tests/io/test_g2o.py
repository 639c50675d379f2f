"""``posegraph.g2o``: write → read round trip, plain GTSAM reads it, missing and malformed files."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from t2m.errors import InputError
from t2m.frontend.posegraph import PoseGraph
from t2m.geometry.se3 import se3_exp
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
    (tmp_path / "bad.g2o").write_text("# a comment\nFIX 0\n")
    with pytest.raises(InputError, match="bad.g2o:2: malformed line"):
        read_g2o(tmp_path / "bad.g2o")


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
    assert [e[0] for e in back.edges] == ["between"] and back.edges[0][5] == "none" and back.priors == []
