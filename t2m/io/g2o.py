"""``WS/posegraph.g2o``: the pose graph of the front end, written and read back.

``VERTEX_SE3:QUAT`` and ``EDGE_SE3:QUAT`` lines (readable by ``gtsam.readG2o``
and g2o; information matrices in g2o's [translation, rotation] order), ``FIX`` of
the first frame (the gauge: g2o leaves a graph without a fixed vertex free to
drift), each prior as an ``EDGE_SE3_PRIOR`` on the identity ``PARAMS_SE3OFFSET``,
plus ``# t2m`` comment lines carrying what plain g2o cannot: the kind of each edge
(odometry / static), robust kernels and the priors' kinds. :func:`write_g2o` writes a
:class:`~t2m.frontend.posegraph.PoseGraph`; :func:`read_g2o` reads both kinds of
line back into a :class:`~t2m.frontend.posegraph.G2oGraph`.

Quaternions: g2o writes ``qx qy qz qw``; t2m's are (w, x, y, z) inside.

Information matrices are written **in g2o's convention**: g2o's ``EDGE_SE3:QUAT``
error is ``[t, q_xyz]`` of ``Z⁻¹ X_i⁻¹ X_j`` (``toVectorMQT``: the vector part of the
unit quaternion, w ≥ 0), and ``q_xyz ≈ φ/2`` for a rotation error φ, while t2m's
(GTSAM's) error is ``[ρ, φ] = Log(Z⁻¹ X_i⁻¹ X_j)``. The same χ² in both needs
``Ω_g2o = S Ω S`` with ``S = diag(1, 1, 1, 2, 2, 2)`` (rotation block × 4, the
translation-rotation blocks × 2): :func:`write_g2o` scales, :func:`read_g2o` scales
back. GTSAM's own ``readG2o`` only reorders the blocks, so a graph it loads from
this file weighs rotations 4× more than t2m's (divide the rotation block by 4, or
read with :func:`read_g2o`). Files written by t2m before this convention (a
``# t2m pose graph`` header without the ``# t2m information: g2o`` line) are read
unscaled.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from t2m.errors import InputError
from t2m.frontend.posegraph import G2oGraph
from t2m.geometry.se3 import matrix_to_quat_wxyz, quat_wxyz_to_matrix
from t2m.io.workspace import atomic_write_text

if TYPE_CHECKING:
    from t2m.frontend.posegraph import PoseGraph

__all__ = ["write_g2o", "read_g2o", "G2oGraph", "G2O_INFO_SCALE", "to_g2o_information", "from_g2o_information"]

#: Ω_g2o = S Ω S, S = diag(G2O_INFO_SCALE): g2o's quaternion error is half the rotation vector.
G2O_INFO_SCALE = np.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0])
_INFO_MARKER = "# t2m information: g2o"
#: Id of the ``PARAMS_SE3OFFSET`` (identity) that the ``EDGE_SE3_PRIOR`` lines refer to.
PRIOR_PARAM_ID = 0


def to_g2o_information(info: np.ndarray) -> np.ndarray:
    """(6, 6) information of the [ρ, φ] error (t2m/GTSAM) → g2o's, of its [t, q_xyz] error."""
    return np.asarray(info, np.float64) * np.outer(G2O_INFO_SCALE, G2O_INFO_SCALE)


def from_g2o_information(info: np.ndarray) -> np.ndarray:
    """The inverse of :func:`to_g2o_information`."""
    return np.asarray(info, np.float64) / np.outer(G2O_INFO_SCALE, G2O_INFO_SCALE)


def write_g2o(path: str | Path, graph: "PoseGraph") -> None:
    """Write the graph and its current estimate (initial pose where not yet optimised) as g2o, atomically.

    Args:
        path: the ``.g2o`` file.
        graph: the pose graph (:meth:`PoseGraph.current_poses` and :meth:`PoseGraph.factor_records`
            are written; covariances become information matrices).
    """
    lines = ["# t2m pose graph: VERTEX_SE3:QUAT = T_w_c per frame; EDGE_SE3:QUAT = T_ci_cj;",
             "# information in g2o order [translation, rotation]; '# t2m' lines: edge kinds, kernels, priors",
             f"{_INFO_MARKER} convention (of the error [t, q_xyz]: the rotation block is 4x GTSAM's)"]
    records = graph.factor_records()
    if any(len(r.keys) == 1 for r in records):
        lines.append(f"PARAMS_SE3OFFSET {PRIOR_PARAM_ID} 0 0 0 0 0 0 1")  # EDGE_SE3_PRIOR's identity sensor offset
    poses = graph.current_poses()
    for i, T in poses.items():
        lines.append(f"VERTEX_SE3:QUAT {i} {_pose_str(T)}")
    if poses:
        lines.append(f"FIX {min(poses)}")  # the gauge: the first frame, the world's origin
    for r in records:
        info = np.linalg.inv(r.cov)
        info = to_g2o_information(0.5 * (info + info.T))
        upper = " ".join(f"{v:.17g}" for v in info[np.triu_indices(6)])
        meta = f"{r.kernel} {r.kernel_k:.17g}"
        if len(r.keys) == 2:
            lines.append(f"# t2m EDGE {r.kind} {r.keys[0]} {r.keys[1]} {meta}")
            lines.append(f"EDGE_SE3:QUAT {r.keys[0]} {r.keys[1]} {_pose_str(r.measured)} {upper}")
        else:
            lines.append(f"# t2m PRIOR {r.kind} {r.keys[0]} {meta} {_pose_str(r.measured)} {upper}")
            lines.append(f"EDGE_SE3_PRIOR {r.keys[0]} {PRIOR_PARAM_ID} {_pose_str(r.measured)} {upper}")
    atomic_write_text(path, "\n".join(lines) + "\n")


def _pose_str(T: np.ndarray) -> str:
    q = matrix_to_quat_wxyz(T[:3, :3])  # (w, x, y, z); g2o writes x y z w
    vals = list(T[:3, 3]) + [q[1], q[2], q[3], q[0]]
    return " ".join(f"{v:.17g}" for v in vals)


def _pose_from(vals: list[str], where: str) -> np.ndarray:
    try:
        x, y, z, qx, qy, qz, qw = (float(v) for v in vals)
    except ValueError:
        raise InputError(f"{where}: expected 7 numbers x y z qx qy qz qw") from None
    T = np.eye(4)
    T[:3, :3] = quat_wxyz_to_matrix(np.array([qw, qx, qy, qz]))
    T[:3, 3] = [x, y, z]
    return T


def _info_from(vals: list[str], where: str, g2o_convention: bool = True) -> np.ndarray:
    try:
        u = np.array([float(v) for v in vals])
    except ValueError:
        raise InputError(f"{where}: bad information matrix entry") from None
    if u.size != 21:
        raise InputError(f"{where}: expected 21 information entries, got {u.size}")
    info = np.zeros((6, 6))
    info[np.triu_indices(6)] = u
    info = info + np.triu(info, 1).T
    return from_g2o_information(info) if g2o_convention else info


def read_g2o(path: str | Path) -> G2oGraph:
    """Read a g2o file written by :func:`write_g2o` (or any SE3:QUAT g2o file).

    Information matrices come back in t2m's convention (of the [ρ, φ] error; module
    docstring), from g2o's in the file.

    Raises:
        InputError: the file is missing or a line is malformed (names file and line).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: pose graph not found (written by `t2m odometry`)")
    g = G2oGraph()
    pending: tuple[str, str] | None = None  # (kind, kernel) of the next EDGE line
    prior_comment = False  # the last line was a '# t2m PRIOR' (its EDGE_SE3_PRIOR repeats it for g2o)
    text = path.read_text()
    # t2m files before the g2o convention: header, no marker (their information is GTSAM's)
    g2o_info = not text.startswith("# t2m pose graph") or _INFO_MARKER in text
    for n, line in enumerate(text.splitlines(), 1):
        where = f"{path}:{n}"
        parts = line.split()
        if not parts:
            continue
        try:
            was_prior, prior_comment = prior_comment, False
            if parts[:2] == ["#", "t2m"] and len(parts) > 2 and parts[2] == "EDGE":
                pending = (parts[3], parts[6])
            elif parts[:2] == ["#", "t2m"] and len(parts) > 2 and parts[2] == "PRIOR":
                kind, i, kernel = parts[3], int(parts[4]), parts[5]
                g.priors.append((kind, i, _pose_from(parts[7:14], where), _info_from(parts[14:], where, g2o_info),
                                 kernel))
                prior_comment = True
            elif parts[0].startswith("#") or parts[0] in ("FIX", "PARAMS_SE3OFFSET"):
                continue
            elif parts[0] == "EDGE_SE3_PRIOR":
                if not was_prior:  # a foreign file's prior (t2m's own came with its comment line)
                    g.priors.append(("prior", int(parts[1]), _pose_from(parts[3:10], where),
                                     _info_from(parts[10:], where, g2o_info), "none"))
            elif parts[0] == "VERTEX_SE3:QUAT":
                g.poses[int(parts[1])] = _pose_from(parts[2:9], where)
            elif parts[0] == "EDGE_SE3:QUAT":
                kind, kernel = pending if pending else ("between", "none")
                pending = None
                g.edges.append((kind, int(parts[1]), int(parts[2]), _pose_from(parts[3:10], where),
                                _info_from(parts[10:], where, g2o_info), kernel))
            else:
                raise InputError(f"{where}: unknown g2o record {parts[0]!r}")
        except (IndexError, ValueError):
            raise InputError(f"{where}: malformed line") from None
    return g
