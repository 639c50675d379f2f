"""t2m.checks: each contract accepts what it promises and names the function and argument when it refuses."""

import numpy as np
import pytest
import torch

from t2m.checks import (
    ROTATION_ORTHO_TOL,
    as_float64,
    as_image,
    as_intrinsics,
    as_mask,
    as_pose,
    check_rotation,
    check_tensor,
    shape_str,
)
from t2m.errors import InputError, T2MError

K = np.array([[500.0, 0.0, 319.5], [0.0, 480.0, 239.5], [0.0, 0.0, 1.0]])


def test_shape_str():
    assert shape_str((3,)) == "(..., 3)"
    assert shape_str((3,), batched=False) == "(3,)"
    assert shape_str((4, 4), batched=False) == "(4, 4)"


def test_as_float64_converts_and_names_the_argument():
    out = as_float64([[1, 2, 3]], "P", "fn", (3,))
    assert out.dtype == np.float64 and out.shape == (1, 3)
    assert as_float64(np.zeros(5), "w", "fn", (5,), batched=False).shape == (5,)
    with pytest.raises(InputError, match=r"^fn: P must have shape \(\.\.\., 3\), got \(2, 2\)$"):
        as_float64(np.zeros((2, 2)), "P", "fn", (3,))
    with pytest.raises(InputError, match=r"^fn: w must have shape \(5,\), got \(1, 5\)$"):
        as_float64(np.zeros((1, 5)), "w", "fn", (5,), batched=False)
    with pytest.raises(InputError, match=r"^fn: P must be finite, got 1 non-finite value\(s\)$"):
        as_float64([np.inf, 0, 0], "P", "fn", (3,))
    with pytest.raises(InputError, match="fn: P must be a numeric array, got str"):
        as_float64("abc", "P", "fn")
    with pytest.raises(InputError, match="fn: P must be a numpy array, got a torch.Tensor"):
        as_float64(torch.zeros(3), "P", "fn")
    assert np.isnan(as_float64([np.nan, 0, 0], "P", "fn", (3,), allow_nan=True)[0])
    with pytest.raises(InputError, match="must be finite"):
        as_float64([np.nan, np.inf, 0], "P", "fn", (3,), allow_nan=True)


def test_errors_are_t2m_errors():
    with pytest.raises(T2MError):
        as_pose(np.eye(3), "T", "fn")


def test_check_tensor():
    x = torch.zeros(2, 6, dtype=torch.float32)
    assert check_tensor(x, "xi", "fn", (6,)) is x
    with pytest.raises(InputError, match=r"^fn: xi must have shape \(\.\.\., 6\), got \(2, 5\)$"):
        check_tensor(torch.zeros(2, 5), "xi", "fn", (6,))
    with pytest.raises(InputError, match="^fn: xi must be float32 or float64, got torch.int64$"):
        check_tensor(torch.zeros(6, dtype=torch.int64), "xi", "fn", (6,))
    with pytest.raises(InputError, match="^fn: xi must be a torch.Tensor, got ndarray$"):
        check_tensor(np.zeros(6), "xi", "fn", (6,))
    bad = torch.full((6,), float("nan"))
    with pytest.raises(InputError, match="^fn: xi must be finite$"):
        check_tensor(bad, "xi", "fn", (6,))
    assert check_tensor(bad, "xi", "fn", (6,), check_finite=False) is bad


def test_rotation_and_pose():
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    check_rotation(R, "R", "fn")
    check_rotation((1.0 + 0.4 * ROTATION_ORTHO_TOL) * R, "R", "fn")  # |RᵀR − I| = 0.8 tol passes
    with pytest.raises(InputError, match=r"^fn: R must be a rotation matrix \(RᵀR = I"):
        check_rotation(2.0 * R, "R", "fn")
    with pytest.raises(InputError, match="fn: R must be a rotation matrix with det"):
        check_rotation(np.diag([1.0, 1.0, -1.0]), "R", "fn")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, [0.1, 0.2, 0.3]
    out = as_pose(T[None].repeat(2, 0).tolist(), "T_w_c", "fn")
    assert out.dtype == np.float64 and out.shape == (2, 4, 4)
    bad = T.copy()
    bad[3, 0] = 0.1
    with pytest.raises(InputError, match=r"^fn: T_w_c must have bottom row \[0, 0, 0, 1\]$"):
        as_pose(bad, "T_w_c", "fn")
    bad = T.copy()
    bad[0, 0] = 2.0
    with pytest.raises(InputError, match=r"fn: T_w_c\[\.\.\., :3, :3\] must be a rotation"):
        as_pose(bad, "T_w_c", "fn")
    with pytest.raises(InputError, match=r"^fn: T_w_c must have shape \(\.\.\., 4, 4\), got \(3, 4\)$"):
        as_pose(T[:3], "T_w_c", "fn")


def test_as_intrinsics():
    out = as_intrinsics(K.tolist(), "K", "fn")
    assert out.dtype == np.float64 and np.array_equal(out, K)
    skewed = K.copy()
    skewed[0, 1] = 2.0
    assert np.array_equal(as_intrinsics(skewed, "K", "fn"), skewed)  # skew is allowed
    prefix = r"^fn: K must be a \(3, 3\) intrinsics matrix"
    with pytest.raises(InputError, match=prefix + r": K must have shape \(3, 3\), got \(2, 2\)$"):
        as_intrinsics(np.eye(2), "K", "fn")
    with pytest.raises(InputError, match=prefix + ": K must be finite"):
        as_intrinsics(np.where(np.eye(3) > 0, np.nan, 0.0), "K", "fn")
    with pytest.raises(InputError, match=prefix + ": K must have fx = K"):
        as_intrinsics(np.diag([0.0, 1.0, 1.0]), "K", "fn")
    general = np.ones((3, 3))
    with pytest.raises(InputError, match=prefix + ": K must be upper triangular with K"):
        as_intrinsics(general, "K", "fn")
    assert np.array_equal(as_intrinsics(general, "K", "fn", upper_triangular=False), general)
    with pytest.raises(InputError, match=prefix + " as a numpy array"):
        as_intrinsics(torch.eye(3), "K", "fn")
    with pytest.raises(InputError, match=r"^Mapper: K_left must be a \(3, 3\)"):
        as_intrinsics(None, "K_left", "Mapper")


def test_as_image():
    img = np.zeros((4, 5, 3), np.float32)
    assert as_image(img, "image", "fn") is img
    assert as_image(img, "image", "fn", (4, 5)) is img
    assert as_image(np.zeros((4, 5, 3)), "left", "fn").dtype == np.float64  # any float dtype is kept
    with pytest.raises(InputError, match=r"^fn: left must be a float RGB image \(H, W, 3\) in \[0, 1\], "
                                         r"got uint8 \(4, 5, 3\)$"):
        as_image(img.astype(np.uint8), "left", "fn")
    with pytest.raises(InputError, match=r"^fn: image must be a float RGB image \(H, W, 3\) in"):
        as_image(img[..., 0], "image", "fn")
    with pytest.raises(InputError, match=r"^fn: image must be a float RGB image \(H, W, 3\) = \(4, 6, 3\) in "
                                         r"\[0, 1\], got float32 \(4, 5, 3\)$"):
        as_image(img, "image", "fn", (4, 6))
    img[1, 1, 1] = np.nan
    assert as_image(img, "image", "fn") is img  # the range and finiteness are the caller's unless asked
    with pytest.raises(InputError, match="^fn: image has NaN or inf values$"):
        as_image(img, "image", "fn", finite=True)


def test_as_mask():
    m = np.zeros((4, 5), bool)
    assert as_mask(None, "mask", "fn") is None
    assert as_mask(m, "mask", "fn") is m
    assert as_mask(m, "mask", "fn", (4, 5)) is m
    bool_mask = r"^fn: {} must be a bool \(H, W\) mask \(True = tissue\)"
    with pytest.raises(InputError, match=bool_mask.format("tissue") + r": tissue must be bool, got uint8 \(4, 5\)$"):
        as_mask(m.astype(np.uint8), "tissue", "fn", (4, 5))
    with pytest.raises(InputError, match=bool_mask.format("mask") + r": mask must have shape \(4, 6\), "
                                                                  r"got bool \(4, 5\)$"):
        as_mask(m, "mask", "fn", (4, 6))
    with pytest.raises(InputError, match=bool_mask.format("mask") + r", got bool \(4, 5, 3\)$"):
        as_mask(np.zeros((4, 5, 3), bool), "mask", "fn")
    cast = as_mask(np.array([[0, 255], [3, 0]], np.uint8), "mask", "fn", cast=True)
    assert cast.dtype == np.bool_ and cast.tolist() == [[False, True], [True, False]]  # nonzero = tissue
    with pytest.raises(InputError, match=r"^fn: mask must be a \(H, W\) mask \(True = tissue\): mask must have shape"):
        as_mask(np.zeros((4, 6), np.uint8), "mask", "fn", (4, 5), cast=True)
