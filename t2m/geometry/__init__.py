"""Geometry core: SE(3)/SO(3) in numpy and torch, the pinhole camera, Umeyama alignment.

Pure math: arrays in, arrays out; no file access. Conventions in ``DESIGN.md``.
"""

from t2m.geometry.align import AlignResult, umeyama
from t2m.geometry.camera import (
    backproject_depth,
    intrinsics,
    lift,
    project,
    project_torch,
    sample_depth,
    scale_intrinsics,
    transform_points,
    transform_points_torch,
)
from t2m.geometry.se3 import (
    hat,
    hat_torch,
    make_pose,
    matrix_to_quat_wxyz,
    matrix_to_quat_wxyz_torch,
    pose_distance,
    project_to_so3,
    quat_wxyz_to_matrix,
    quat_wxyz_to_matrix_torch,
    se3_adjoint,
    se3_compose,
    se3_compose_torch,
    se3_exp,
    se3_exp_torch,
    se3_inverse,
    se3_inverse_torch,
    se3_log,
    se3_log_torch,
    se3_perturb_torch,
    so3_exp,
    so3_exp_torch,
    so3_log,
    so3_log_torch,
    vee,
    vee_torch,
)

__all__ = [
    "AlignResult", "umeyama",
    "backproject_depth", "intrinsics", "lift", "project", "project_torch", "sample_depth",
    "scale_intrinsics", "transform_points", "transform_points_torch",
    "hat", "hat_torch", "make_pose", "matrix_to_quat_wxyz", "matrix_to_quat_wxyz_torch",
    "pose_distance", "project_to_so3", "quat_wxyz_to_matrix", "quat_wxyz_to_matrix_torch",
    "se3_adjoint", "se3_compose", "se3_compose_torch", "se3_exp", "se3_exp_torch",
    "se3_inverse", "se3_inverse_torch", "se3_log", "se3_log_torch", "se3_perturb_torch", "so3_exp", "so3_exp_torch",
    "so3_log", "so3_log_torch", "vee", "vee_torch",
]
