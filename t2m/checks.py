"""Contract checks at the public boundary: arrays, tensors, poses, K, images, masks.

Every public function of t2m checks its inputs on entry (``DESIGN.md``,
"Errors") with one of these, so a contract is written once and its message
reads the same everywhere. Each check takes the argument's ``name`` and the
public function's name ``fn``, raises :class:`~t2m.errors.InputError` with a
message ``"<fn>: <name> must ..., got ..."`` and otherwise returns the
argument, converted where the contract says so (``as_*``) or unchanged
(``check_*``).

Example:
    >>> K = as_intrinsics([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]], "K", "project")
    >>> as_pose(np.eye(3), "T_w_c", "render")
    Traceback (most recent call last):
    ...
    t2m.errors.InputError: render: T_w_c must have shape (..., 4, 4), got (3, 3)
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from t2m.errors import InputError

__all__ = [
    "ROTATION_ORTHO_TOL",
    "shape_str",
    "as_float64",
    "check_tensor",
    "check_rotation",
    "as_pose",
    "as_intrinsics",
    "as_image",
    "as_mask",
]

# A rotation matrix given to a numpy function may differ from orthonormal by this
# much (max |RᵀR − I|): poses read from text files carry ~1e-7 rounding.
ROTATION_ORTHO_TOL = 1e-5


def shape_str(tail: tuple[int, ...], batched: bool = True) -> str:
    """How a message writes a shape: ``(..., 3)`` batched, ``(3,)`` / ``(3, 3)`` not."""
    inner = ", ".join(str(d) for d in tail)
    if batched:
        return f"(..., {inner})"
    return f"({inner},)" if len(tail) == 1 else f"({inner})"


# ----------------------------------------------------------------------------
# arrays and tensors
# ----------------------------------------------------------------------------


def as_float64(x: Any, name: str, fn: str, tail: tuple[int, ...] = (), batched: bool = True,
               allow_nan: bool = False) -> np.ndarray:
    """Return ``x`` as a float64 array whose trailing shape is ``tail``.

    Args:
        x: array-like (not a torch.Tensor: the ``*_torch`` functions take those).
        name, fn: the argument and the public function, for the message.
        tail: required trailing shape; ``()`` checks only that ``x`` is numeric.
        batched: any leading dimensions allowed (``(..., *tail)``); False: exactly ``tail``.
        allow_nan: NaN passes (inf never does).

    Raises:
        InputError: ``x`` is a tensor, not numeric, of the wrong shape, or not finite.
    """
    if isinstance(x, torch.Tensor):
        raise InputError(f"{fn}: {name} must be a numpy array, got a torch.Tensor "
                         f"(use the *_torch function)")
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{fn}: {name} must be a numeric array, got {type(x).__name__}") from None
    ok = arr.ndim >= len(tail) if batched else arr.ndim == len(tail)
    if ok and tail:
        ok = arr.shape[arr.ndim - len(tail):] == tail
    if not ok:
        raise InputError(f"{fn}: {name} must have shape {shape_str(tail, batched)}, "
                         f"got {tuple(arr.shape)}")
    bad = ~np.isfinite(arr)
    if allow_nan:
        bad &= ~np.isnan(arr)
    if bad.any():
        raise InputError(f"{fn}: {name} must be finite, got {int(bad.sum())} non-finite value(s)")
    return arr


def check_tensor(x: Any, name: str, fn: str, tail: tuple[int, ...] = (),
                 check_finite: bool = True) -> torch.Tensor:
    """Check a float32/float64 tensor with trailing shape ``tail`` (any leading dims); return it.

    ``check_finite`` reads a flag back from the device (``.item()``, a sync):
    pass False in hot loops.

    Raises:
        InputError: not a tensor, another dtype, the wrong shape, or not finite.
    """
    if not isinstance(x, torch.Tensor):
        raise InputError(f"{fn}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dtype not in (torch.float32, torch.float64):
        raise InputError(f"{fn}: {name} must be float32 or float64, got {x.dtype}")
    if x.ndim < len(tail) or tuple(x.shape[x.ndim - len(tail):]) != tail:
        raise InputError(f"{fn}: {name} must have shape {shape_str(tail, True)}, "
                         f"got {tuple(x.shape)}")
    if check_finite and not bool(torch.isfinite(x).all().item()):
        raise InputError(f"{fn}: {name} must be finite")
    return x


# ----------------------------------------------------------------------------
# rotations and poses
# ----------------------------------------------------------------------------


def check_rotation(R: np.ndarray, name: str, fn: str) -> None:
    """Raise InputError unless every matrix of the float array ``R`` (..., 3, 3) is a rotation.

    A rotation here is orthonormal within :data:`ROTATION_ORTHO_TOL` (max
    ``|RᵀR − I|``) with ``det R > 0``.
    """
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3))
    if err.size and err.max() > ROTATION_ORTHO_TOL:
        raise InputError(f"{fn}: {name} must be a rotation matrix (RᵀR = I within "
                         f"{ROTATION_ORTHO_TOL:g}), got max |RᵀR − I| = {err.max():.3g}")
    if R.size and (np.linalg.det(R) <= 0).any():
        raise InputError(f"{fn}: {name} must be a rotation matrix with det(R) = +1, "
                         f"got a reflection")


def as_pose(T: Any, name: str, fn: str) -> np.ndarray:
    """Return ``T`` as a float64 (..., 4, 4) rigid transform ``[[R, t], [0, 1]]``.

    Raises:
        InputError: the shape, non-finite values, a bottom row other than
            ``[0, 0, 0, 1]`` (within :data:`ROTATION_ORTHO_TOL`) or an ``R``
            that is not a rotation (:func:`check_rotation`).
    """
    arr = as_float64(T, name, fn, (4, 4))
    bottom = arr[..., 3, :]
    if np.abs(bottom - np.array([0.0, 0.0, 0.0, 1.0])).max(initial=0.0) > ROTATION_ORTHO_TOL:
        raise InputError(f"{fn}: {name} must have bottom row [0, 0, 0, 1]")
    check_rotation(arr[..., :3, :3], f"{name}[..., :3, :3]", fn)
    return arr


# ----------------------------------------------------------------------------
# camera and images
# ----------------------------------------------------------------------------


def as_intrinsics(K: Any, name: str, fn: str, *, upper_triangular: bool = True) -> np.ndarray:
    """Return ``K`` as a float64 (3, 3) pinhole intrinsics matrix.

    Always: shape (3, 3), finite, ``fx = K[0, 0] > 0`` and ``fy = K[1, 1] > 0``.
    With ``upper_triangular`` (the contract of ``t2m.geometry.camera``) also
    ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` exactly (skew ``s`` allowed).

    Raises:
        InputError: naming ``fn`` and ``name``; every message starts
            ``"<fn>: <name> must be a (3, 3) intrinsics matrix"``.
    """
    what = f"{fn}: {name} must be a (3, 3) intrinsics matrix"
    if isinstance(K, torch.Tensor):
        raise InputError(f"{what} as a numpy array, got a torch.Tensor")
    try:
        arr = np.asarray(K, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{what}, got {type(K).__name__}") from None
    if arr.shape != (3, 3):
        raise InputError(f"{what}: {name} must have shape (3, 3), got {tuple(arr.shape)}")
    if not np.isfinite(arr).all():
        raise InputError(f"{what}: {name} must be finite, got\n{arr}")
    if upper_triangular and (arr[2, 0] != 0.0 or arr[2, 1] != 0.0 or arr[2, 2] != 1.0 or arr[1, 0] != 0.0):
        raise InputError(f"{what}: {name} must be upper triangular with K[2, 2] = 1, got\n{arr}")
    if arr[0, 0] <= 0.0 or arr[1, 1] <= 0.0:
        raise InputError(f"{what}: {name} must have fx = K[0, 0] > 0 and fy = K[1, 1] > 0, "
                         f"got fx={arr[0, 0]:g}, fy={arr[1, 1]:g}")
    return arr


def _hw(shape: tuple[int, ...] | None, extra: str = "") -> str:
    return "" if shape is None else f" = ({shape[0]}, {shape[1]}{extra})"


def as_image(image: Any, name: str, fn: str, shape: tuple[int, int] | None = None, *,
             finite: bool = False) -> np.ndarray:
    """Return ``image`` as an array after checking it is a float RGB image (H, W, 3).

    The dtype is kept (any float; ``DESIGN.md``: float32 RGB in [0, 1]); the
    range is not checked (renders and filtered images overshoot a little).

    Args:
        image: the image.
        name, fn: the argument and the public function, for the message.
        shape: required ``(H, W)``, or None for any size.
        finite: also refuse NaN and inf.

    Raises:
        InputError: another number of dimensions or channels, a non-float
            dtype, another size (``"<fn>: <name> must be a float RGB image
            (H, W, 3) ..."``), or (with ``finite``) NaN/inf values.
    """
    img = np.asarray(image)
    if (img.ndim != 3 or img.shape[2] != 3 or not np.issubdtype(img.dtype, np.floating)
            or (shape is not None and img.shape[:2] != tuple(shape))):
        raise InputError(f"{fn}: {name} must be a float RGB image (H, W, 3){_hw(shape, ', 3')} in [0, 1], "
                         f"got {img.dtype} {tuple(img.shape)}")
    if finite and not np.all(np.isfinite(img)):
        raise InputError(f"{fn}: {name} has NaN or inf values")
    return img


def as_mask(mask: Any, name: str, fn: str, shape: tuple[int, int] | None = None, *,
            cast: bool = False) -> np.ndarray | None:
    """Return a tissue mask, bool (H, W) with True = tissue; None stays None.

    Args:
        mask: the mask, or None (no mask).
        name, fn: the argument and the public function, for the message.
        shape: required ``(H, W)``, or None for any 2-D shape.
        cast: accept any dtype and return ``mask.astype(bool)`` (nonzero =
            tissue, as mask files); False: the dtype must be bool already.

    Raises:
        InputError: another shape (or not 2-D), or (without ``cast``) not bool;
            every message starts ``"<fn>: <name> must be a [bool ](H, W) mask"``.
    """
    if mask is None:
        return None
    m = np.asarray(mask)
    what = f"{fn}: {name} must be a {'' if cast else 'bool '}(H, W) mask (True = tissue)"
    got = f"got {m.dtype} {tuple(m.shape)}"
    if shape is not None and m.shape != tuple(shape):
        raise InputError(f"{what}: {name} must have shape {tuple(shape)}, {got}")
    if m.ndim != 2:
        raise InputError(f"{what}, {got}")
    if cast:
        return m.astype(bool, copy=False)
    if m.dtype != np.bool_:
        raise InputError(f"{what}: {name} must be bool, {got}")
    return m
