"""A COLMAP sparse model of t2m's trajectory, so other 3DGS trainers can start from it.

:func:`write_colmap_model` builds a ``pycolmap.Reconstruction`` with one
``PINHOLE`` camera (the rectified left camera: no distortion), one image per
frame with its pose, and the fused 3D points (no 2D observations: tracks are
empty, reprojection errors unknown), and writes it as a COLMAP model folder:
``cameras``, ``images``, ``points3D`` (and, as COLMAP 3.12+ / pycolmap 4
write them, ``rigs`` and ``frames``: one trivial rig, one frame per image),
``.bin`` and/or ``.txt``.

Conventions: COLMAP stores ``cam_from_world`` = ``T_c_w`` (world-to-camera),
OpenCV camera axes (as t2m), quaternions (w, x, y, z) in the text files.

Pixel centres: t2m (as OpenCV) puts the centre of pixel (col u, row v) at image
coordinates (u, v), so a centred 320-wide camera has cx = 159.5; COLMAP puts the
upper-left *corner* of the image at (0, 0) and that pixel's centre at (0.5, 0.5)
(a centred 320-wide COLMAP camera has cx = 160, ``pycolmap.Camera.create``), and
the trainers that read COLMAP models render pixel (u, v) at (u + 0.5, v + 0.5)
(gsplat's ``pixel_coords = ... + 0.5``, nerfstudio's ``pixel_offset=0.5``). The
writer adds :data:`COLMAP_PIXEL_CENTRE` to cx and cy, the reader subtracts it.
Trainers (Inria 3DGS, gsplat, nerfstudio) expect the scene folder laid out as
``<scene>/images/<name>`` and ``<scene>/sparse/0/{cameras,images,points3D}.bin``;
``image_names`` are the names under ``images/``.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from t2m.checks import as_intrinsics
from t2m.errors import InputError
from t2m.imageops import to_uint8

#: Largest accepted max |RᵀR − I| of a pose passed to the writer.
ORTHO_TOL = 1e-6
#: COLMAP principal point = t2m's (OpenCV's, pixel centres at integers) + this, px.
COLMAP_PIXEL_CENTRE = 0.5


def _check_inputs(K: Any, width: int, height: int, T_w_c: Any, image_names: Sequence[str], points_xyz: Any,
                  points_rgb: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    fn = "write_colmap_model"
    K = as_intrinsics(K, "K", fn, upper_triangular=False)
    if abs(K[0, 1]) > 1e-9 or not np.allclose(K[2], [0, 0, 1]):
        raise InputError(f"{fn}: K must be a pinhole matrix (no skew, last row [0, 0, 1])")
    if int(width) <= 0 or int(height) <= 0:
        raise InputError(f"{fn}: image size must be positive, got {width}x{height}")
    T = _check_poses(T_w_c, fn)
    names = [str(n) for n in image_names]
    if len(names) != len(T):
        raise InputError(f"{fn}: {len(T)} poses but {len(names)} image names")
    if len(set(names)) != len(names) or any(not n or "\n" in n or n != n.strip() for n in names):
        raise InputError(f"{fn}: image names must be unique, non-empty, without newlines or surrounding spaces")
    P = np.asarray(points_xyz, np.float64)
    if P.size == 0:
        P = np.zeros((0, 3))
    elif P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"{fn}: points_xyz must have shape (M, 3), got {np.shape(points_xyz)}")
    if not np.all(np.isfinite(P)):
        raise InputError(f"{fn}: points_xyz has non-finite values")
    return K, T, P, _check_colours(points_rgb, P, fn)


def _check_poses(T_w_c: Any, fn: str) -> np.ndarray:
    """(N, 4, 4) float64 finite camera-to-world poses with proper rotations."""
    T = np.asarray(T_w_c, np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{fn}: T_w_c must be a finite (N, 4, 4) array of poses, got {np.shape(T_w_c)}")
    R = T[:, :3, :3]
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2)) if len(T) else np.zeros(0)
    if np.any(err > ORTHO_TOL) or np.any(np.linalg.det(R) <= 0):
        raise InputError(f"{fn}: T_w_c[{int(np.argmax(err))}] rotation is not a rotation")
    return T


def _check_colours(points_rgb: Any, P: np.ndarray, fn: str) -> np.ndarray:
    """(M, 3) uint8 point colours: grey when None, uint8 as given, float [0, 1] rounded half-up."""
    if points_rgb is None:
        return np.full((len(P), 3), 128, np.uint8)
    C = np.asarray(points_rgb)
    if C.shape != P.shape:
        raise InputError(f"{fn}: points_rgb must have shape ({len(P)}, 3), got {C.shape}")
    if C.dtype == np.uint8:
        return C
    C = np.asarray(C, np.float64)
    if not np.all(np.isfinite(C)) or C.min(initial=0) < 0 or C.max(initial=0) > 1:
        raise InputError(f"{fn}: float points_rgb must be in [0, 1] (or pass uint8)")
    return to_uint8(C, "half_up")


def build_reconstruction(K: Any, width: int, height: int, T_w_c: Any, image_names: Sequence[str],
                         points_xyz: Any, points_rgb: Any = None):
    """The ``pycolmap.Reconstruction`` that :func:`write_colmap_model` writes (same arguments)."""
    from t2m.signals import import_native

    pycolmap = import_native("pycolmap")  # its glog handler off SIGTERM

    K, T, P, C = _check_inputs(K, width, height, T_w_c, image_names, points_xyz, points_rgb)
    rec = pycolmap.Reconstruction()
    c = COLMAP_PIXEL_CENTRE  # OpenCV -> COLMAP pixel-centre convention (module docstring)
    cam = pycolmap.Camera(model="PINHOLE", width=int(width), height=int(height),
                          params=[K[0, 0], K[1, 1], K[0, 2] + c, K[1, 2] + c], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)  # pycolmap 4: images belong to frames of a rig
    T_c_w = np.linalg.inv(T)
    for i, name in enumerate(image_names):
        image = pycolmap.Image(name=str(name), camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(T_c_w[i, :3, :4]))
    for p, c in zip(P, C):
        rec.add_point3D(p, pycolmap.Track(), c)
    return rec


def write_colmap_model(out_dir: str | Path, K: Any, width: int, height: int, T_w_c: Any,
                       image_names: Sequence[str], points_xyz: Any, points_rgb: Any = None,
                       binary: bool = True, text: bool = False) -> Path:
    """Write a COLMAP sparse model (one PINHOLE camera, posed images, 3D points).

    The folder is written next to ``out_dir`` under a temporary name and then
    renamed over it, so an interrupted export leaves the old model or the new
    one, never a mix.

    Args:
        out_dir: the model folder (e.g. ``WS/colmap/sparse/0``); replaced if it exists.
        K: (3, 3) intrinsics of the rectified left camera, px (fx, fy, cx, cy used),
            t2m/OpenCV convention (written with cx, cy + 0.5: COLMAP's).
        width, height: image size, px.
        T_w_c: (N, 4, 4) camera-to-world poses, metres.
        image_names: N file names (relative to the trainer's ``images/`` folder).
        points_xyz: (M, 3) world points, metres (M may be 0).
        points_rgb: (M, 3) uint8 colours, or float in [0, 1]; None = grey.
        binary: write ``*.bin``.
        text: write ``*.txt`` (both may be on; COLMAP reads either).

    Returns:
        ``out_dir`` as a Path.

    Raises:
        InputError: bad shapes, non-rotations, mismatched names, or an
            unwritable folder.
    """
    if not (binary or text):
        raise InputError("write_colmap_model: at least one of binary and text must be True")
    rec = build_reconstruction(K, width, height, T_w_c, image_names, points_xyz, points_rgb)
    out = Path(out_dir)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    except OSError as exc:
        raise InputError(f"{out}: cannot write ({exc.strerror or exc})") from None
    old = None
    try:
        if binary:
            rec.write_binary(str(tmp))
        if text:
            rec.write_text(str(tmp))
        if out.exists():
            if not out.is_dir():
                raise InputError(f"{out}: exists and is not a folder")
            old = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".old", dir=out.parent))
            os.replace(out, old / out.name)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        if old is not None and (old / out.name).exists() and not out.exists():
            os.replace(old / out.name, out)  # put the previous model back
        raise
    finally:
        if old is not None:
            with contextlib.suppress(OSError):
                shutil.rmtree(old)
    return out


def read_colmap_model(model_dir: str | Path) -> dict[str, Any]:
    """Read a COLMAP model back into t2m conventions (for tests and checks).

    Returns:
        dict with ``K`` (3, 3, t2m/OpenCV pixel centres: COLMAP's cx, cy − 0.5), ``width``,
        ``height``, ``names`` (sorted by image id), ``T_w_c`` (N, 4, 4), ``points_xyz``
        (M, 3), ``points_rgb`` (M, 3) uint8.

    Raises:
        InputError: the folder does not hold a model with exactly one camera.
    """
    from t2m.signals import import_native

    pycolmap = import_native("pycolmap")  # its glog handler off SIGTERM

    path = Path(model_dir)
    if not path.is_dir():
        raise InputError(f"{path}: COLMAP model folder not found")
    try:
        rec = pycolmap.Reconstruction(str(path))
    except Exception as exc:  # pycolmap raises plain RuntimeError / ValueError
        raise InputError(f"{path}: not a readable COLMAP model ({exc})") from None
    if rec.num_cameras() != 1:
        raise InputError(f"{path}: expected one camera, found {rec.num_cameras()}")
    cam = next(iter(rec.cameras.values()))
    ids = sorted(rec.images)
    T = np.tile(np.eye(4), (len(ids), 1, 1))
    for k, iid in enumerate(ids):
        M = np.eye(4)
        M[:3, :4] = rec.images[iid].cam_from_world().matrix()
        T[k] = np.linalg.inv(M)
    pids = sorted(rec.points3D)
    K = np.array(cam.calibration_matrix(), np.float64)
    K[:2, 2] -= COLMAP_PIXEL_CENTRE
    return {"K": K, "width": int(cam.width), "height": int(cam.height),
            "names": [rec.images[i].name for i in ids], "T_w_c": T,
            "points_xyz": np.array([rec.points3D[p].xyz for p in pids]).reshape(-1, 3),
            "points_rgb": np.array([rec.points3D[p].color for p in pids], np.uint8).reshape(-1, 3)}


def write_colmap_masks(masks_dir: str | Path, image_names: Sequence[str], masks: Sequence[Any]) -> Path:
    """Write one mask per image for the trainers' ``masks/`` folder (nerfstudio ``--masks-path``).

    Each mask is a single-channel 8-bit PNG named like its image with the suffix
    ``.png`` (nerfstudio's ``(masks/<image name>).with_suffix(".png")``), 255 where
    the pixel is used (tissue) and 0 where it is ignored (tools, outside the
    rectified region): nerfstudio reads a mask as ``bool``, nonzero = keep.

    Args:
        masks_dir: the folder (e.g. ``WS/colmap/masks``), created when missing.
        image_names: the N names under ``images/``.
        masks: N (H, W) bool masks (True = keep).

    Returns:
        ``masks_dir`` as a Path.

    Raises:
        InputError: mismatched lengths or a mask that is not 2-D.
    """
    from t2m.io.workspace import atomic_write_image

    names = [str(n) for n in image_names]
    masks = list(masks)
    if len(masks) != len(names):
        raise InputError(f"write_colmap_masks: {len(names)} image names but {len(masks)} masks")
    out = Path(masks_dir)
    for name, m in zip(names, masks):
        m = np.asarray(m, bool)
        if m.ndim != 2:
            raise InputError(f"write_colmap_masks: the mask of {name} must be (H, W), got {m.shape}")
        atomic_write_image(out / Path(name).with_suffix(".png"), np.where(m, 255, 0).astype(np.uint8))
    return out
