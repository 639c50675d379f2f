"""The standard 3DGS Gaussian PLY (the Inria layout), written and read without extra dependencies.

Layout (graphdeco-inria/gaussian-splatting ``GaussianModel.save_ply``; see
``docs/exports.md``): ``format binary_little_endian 1.0``, one ``element vertex
N``, every property ``float`` (float32), in this order::

    x y z  nx ny nz  f_dc_0 f_dc_1 f_dc_2  f_rest_0 .. f_rest_{3((d+1)^2-1)-1}
    opacity  scale_0 scale_1 scale_2  rot_0 rot_1 rot_2 rot_3

Values are stored **before activation**, as the viewers expect: ``opacity`` is
the logit (viewer applies a sigmoid), ``scale_*`` the natural log of the
standard deviation in metres (viewer applies exp), ``rot_*`` a (w, x, y, z)
quaternion (viewer normalises it), ``f_dc_*`` the degree-0 SH coefficient
(colour = 0.5 + C0 * f_dc). Normals are zero. ``f_rest`` is channel-major: all
red higher-order coefficients first, then green, then blue (Inria's
``features_rest.transpose(1, 2).flatten(1)``).

The reader takes properties by name, so it also reads files from other tools
(gsplat's without normals, extra properties, other property orders, float64).
"""

from __future__ import annotations

import io
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.imageops import SH_C0, rgb_to_sh, sh_to_rgb  # noqa: F401 (SH_C0: part of this module's API)
from t2m.io.workspace import atomic_write_bytes

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_MAX_HEADER_BYTES = 1 << 20


def rgb_to_sh_dc(rgb: Any) -> np.ndarray:
    """SH degree-0 coefficient of a colour: ``(rgb - 0.5) / C0`` (Inria ``RGB2SH``).

    Args:
        rgb: (..., 3) colours in [0, 1].

    Returns:
        (..., 3) float32 ``f_dc``.

    Example:
        >>> float(rgb_to_sh_dc([0.5, 0.5, 0.5])[0])
        0.0
    """
    return rgb_to_sh(np.asarray(rgb, np.float64)).astype(np.float32)


def sh_dc_to_rgb(f_dc: Any) -> np.ndarray:
    """Colour of an SH degree-0 coefficient: ``0.5 + C0 * f_dc`` (unclipped), float32."""
    return sh_to_rgb(np.asarray(f_dc, np.float64)).astype(np.float32)


def gaussian_property_names(sh_degree: int = 0) -> list[str]:
    """The property names of the Inria layout for ``sh_degree``, in file order (62 for degree 3)."""
    if sh_degree < 0:
        raise InputError(f"gaussian_property_names: sh_degree must be >= 0, got {sh_degree}")
    n_rest = 3 * ((sh_degree + 1) ** 2 - 1)
    return (["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
            + [f"f_rest_{i}" for i in range(n_rest)]
            + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])


@dataclass
class GaussiansPly:
    """Gaussians as stored in a 3DGS PLY (pre-activation values, float32).

    Attributes:
        means: (N, 3) centres, metres.
        f_dc: (N, 3) SH degree-0 coefficients.
        f_rest: (N, K, 3) higher-order SH coefficients, K = (d+1)^2 - 1 (K = 0 for degree 0).
        opacity_logit: (N,) logit of the opacity.
        log_scales: (N, 3) log of the axis standard deviations (log metres).
        quats_wxyz: (N, 4) rotations, (w, x, y, z), as stored (not normalised).
        sh_degree: d.
    """

    means: np.ndarray
    f_dc: np.ndarray
    f_rest: np.ndarray
    opacity_logit: np.ndarray
    log_scales: np.ndarray
    quats_wxyz: np.ndarray
    sh_degree: int

    def __len__(self) -> int:
        return int(self.means.shape[0])


def _as_f32(a: Any, shape: tuple, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=np.float32)
    if arr.shape != shape:
        want = "(" + ", ".join(str(s) for s in shape) + ")"
        raise InputError(f"write_gaussians_ply: {name} must have shape {want}, got {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"write_gaussians_ply: {name} has non-finite values")
    return arr


def _sh_degree_of(k: int, where: str) -> int:
    d = int(round(np.sqrt(k + 1))) - 1
    if d < 0 or (d + 1) ** 2 - 1 != k:
        raise InputError(f"{where}: {k} higher-order SH coefficients per channel is not (d+1)^2 - 1 for any degree d")
    return d


def gaussians_ply_bytes(means: Any, f_dc: Any, opacity_logit: Any, log_scales: Any, quats_wxyz: Any,
                        f_rest: Any = None) -> bytes:
    """The bytes of a 3DGS PLY (see :func:`write_gaussians_ply` for the arguments)."""
    means = np.asarray(means)
    if means.ndim != 2 or means.shape[1] != 3:
        raise InputError(f"write_gaussians_ply: means must have shape (N, 3), got {means.shape}")
    n = means.shape[0]
    cols = [_as_f32(means, (n, 3), "means"), np.zeros((n, 3), np.float32), _as_f32(f_dc, (n, 3), "f_dc")]
    if f_rest is None:
        sh_degree = 0
    else:
        fr = np.asarray(f_rest)
        if fr.ndim != 3 or fr.shape[0] != n or fr.shape[2] != 3:
            raise InputError(f"write_gaussians_ply: f_rest must have shape (N, K, 3) with N = {n}, got {fr.shape}")
        sh_degree = _sh_degree_of(fr.shape[1], "write_gaussians_ply: f_rest")
        if fr.shape[1]:
            # channel-major as Inria: (N, K, 3) -> (N, 3, K) -> (N, 3K)
            cols.append(_as_f32(fr, fr.shape, "f_rest").transpose(0, 2, 1).reshape(n, -1))
    cols += [_as_f32(opacity_logit, (n,), "opacity_logit")[:, None], _as_f32(log_scales, (n, 3), "log_scales"),
             _as_f32(quats_wxyz, (n, 4), "quats_wxyz")]
    data = np.ascontiguousarray(np.concatenate(cols, axis=1), dtype="<f4")
    names = gaussian_property_names(sh_degree)
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {n}\n"
    header += "".join(f"property float {p}\n" for p in names) + "end_header\n"
    return header.encode("ascii") + data.tobytes()


def write_gaussians_ply(path: str | Path, means: Any, f_dc: Any, opacity_logit: Any, log_scales: Any,
                        quats_wxyz: Any, f_rest: Any = None) -> None:
    """Write Gaussians as the standard 3DGS binary PLY, atomically.

    Args:
        path: the ``.ply`` to write.
        means: (N, 3) centres, metres (world frame).
        f_dc: (N, 3) SH degree-0 coefficients (see :func:`rgb_to_sh_dc`).
        opacity_logit: (N,) opacity before the sigmoid.
        log_scales: (N, 3) log standard deviations, log metres.
        quats_wxyz: (N, 4) rotations (w, x, y, z), need not be normalised.
        f_rest: None (SH degree 0: no ``f_rest_*`` properties) or (N, K, 3)
            higher-order SH, K = (d+1)^2 - 1, coefficient-major as 3DGS keeps
            ``features_rest``; written channel-major.

    All values are cast to float32 (the format's type). Torch tensors are fine
    (``.detach().cpu()`` them first).

    Raises:
        InputError: a shape that does not match N, an impossible K, or
            non-finite values (named by argument).
    """
    atomic_write_bytes(path, gaussians_ply_bytes(means, f_dc, opacity_logit, log_scales, quats_wxyz, f_rest))


def _parse_header(path: Path, raw: bytes) -> tuple[str, list[tuple[str, int, list[tuple[str, str]]]], int]:
    """(format, [(element, count, [(property, dtype)])], header length in bytes)."""
    if not raw.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (no 'ply' magic)")
    m = re.search(rb"end_header\r?\n", raw[:_MAX_HEADER_BYTES])
    if not m:
        raise InputError(f"{path}: malformed PLY header (no end_header line)")
    try:
        lines = raw[: m.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: malformed PLY header (not ASCII)") from None
    fmt, elements = None, []
    for n, line in enumerate(lines[1:], start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and tok[2].isdigit():
            elements.append((tok[1], int(tok[2]), []))
        elif tok[0] == "property" and elements:
            if tok[1] == "list":
                raise InputError(
                    f"{path}: header line {n}: list property {tok[-1]!r} in a Gaussian PLY is not supported"
                )
            if len(tok) != 3 or tok[1] not in _PLY_TYPES:
                raise InputError(f"{path}: header line {n}: malformed property line {line!r}")
            elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
        else:
            raise InputError(f"{path}: header line {n}: malformed PLY header line {line!r}")
    if fmt not in ("binary_little_endian", "binary_big_endian", "ascii"):
        raise InputError(f"{path}: malformed PLY header (format {fmt!r})")
    return fmt, elements, m.end()


def read_gaussians_ply(path: str | Path) -> GaussiansPly:
    """Read a 3DGS PLY by property name (t2m's, Inria's, gsplat's, ...).

    Normals and unknown properties are ignored; the SH degree follows from the
    number of ``f_rest_*`` properties.

    Args:
        path: the ``.ply`` file.

    Returns:
        A :class:`GaussiansPly` (float32 arrays; ``f_rest`` (N, K, 3)).

    Raises:
        InputError: missing file, a malformed header, no ``vertex`` element,
            a missing required property, a truncated body (each naming the file).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: Gaussian PLY not found")
    raw = path.read_bytes()
    fmt, elements, start = _parse_header(path, raw)
    if not elements or elements[0][0] != "vertex":
        raise InputError(f"{path}: a Gaussian PLY must start with a 'vertex' element")
    _, n, props = elements[0]
    names = [p for p, _ in props]
    need = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
            "rot_0", "rot_1", "rot_2", "rot_3"]
    missing = [p for p in need if p not in names]
    if missing:
        raise InputError(
            f"{path}: not a 3DGS PLY: missing propert{'y' if len(missing) == 1 else 'ies'} {', '.join(missing)}"
        )
    if len(set(names)) != len(names):
        raise InputError(f"{path}: malformed PLY header (a property name appears twice)")
    if fmt == "ascii":
        try:
            table = np.loadtxt(io.StringIO(raw[start:].decode("ascii")), dtype=np.float64, ndmin=2, max_rows=n)
        except (ValueError, UnicodeDecodeError) as exc:
            raise InputError(f"{path}: malformed ASCII PLY body ({exc})") from None
        if table.shape != (n, len(names)):
            raise InputError(f"{path}: ASCII body has shape {table.shape}, header says ({n}, {len(names)})")
        col = {p: table[:, i] for i, p in enumerate(names)}
    else:
        end = "<" if fmt == "binary_little_endian" else ">"
        dtype = np.dtype([(p, end + t) for p, t in props])
        if len(raw) - start < n * dtype.itemsize:
            raise InputError(
                f"{path}: truncated PLY body: {len(raw) - start} bytes for {n} vertices of {dtype.itemsize} bytes"
            )
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=start)
        col = {p: rec[p] for p in names}
    rest = sorted((int(p[7:]), p) for p in names if re.fullmatch(r"f_rest_\d+", p))
    if [i for i, _ in rest] != list(range(len(rest))) or len(rest) % 3:
        raise InputError(f"{path}: f_rest_* properties must be f_rest_0 .. f_rest_(3K-1), got {len(rest)}")
    k = len(rest) // 3
    degree = _sh_degree_of(k, str(path))

    def stack(keys: list[str]) -> np.ndarray:
        return (
            np.stack([np.asarray(col[c], np.float32) for c in keys], axis=1)
            if keys
            else np.zeros((n, 0), np.float32)
        )

    f_rest = stack([p for _, p in rest]).reshape(n, 3, k).transpose(0, 2, 1).copy()  # channel-major -> (N, K, 3)
    return GaussiansPly(
        means=stack(["x", "y", "z"]), f_dc=stack(["f_dc_0", "f_dc_1", "f_dc_2"]), f_rest=f_rest,
        opacity_logit=np.asarray(col["opacity"], np.float32).copy(),
        log_scales=stack(["scale_0", "scale_1", "scale_2"]),
        quats_wxyz=stack(["rot_0", "rot_1", "rot_2", "rot_3"]), sh_degree=degree)


def write_points_ply(path: str | Path, points: Any, colors: Any = None) -> int:
    """A coloured point cloud as a binary PLY (``x y z`` float, ``red green blue`` uchar), atomically.

    Open3D (``o3d.io.read_point_cloud``), MeshLab, CloudCompare and ``plyfile`` read it.

    Args:
        points: (N, 3) positions (metres); non-finite rows are dropped.
        colors: (N, 3) RGB in [0, 1], or None (no colour properties).

    Returns:
        The number of points written.
    """
    P = np.asarray(points, np.float64).reshape(-1, 3)
    keep = np.isfinite(P).all(axis=1)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        C = np.asarray(colors, np.float64).reshape(-1, 3)
        if len(C) != len(P):
            raise InputError(f"write_points_ply: {len(C)} colours for {len(P)} points")
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rec = np.zeros(int(keep.sum()), dtype=fields)
    for k, name in enumerate("xyz"):
        rec[name] = P[keep, k]
    if colors is not None:
        rgb = np.clip(np.rint(C[keep] * 255.0), 0, 255).astype(np.uint8)
        for k, name in enumerate(("red", "green", "blue")):
            rec[name] = rgb[:, k]
    header = "ply\nformat binary_little_endian 1.0\n" + f"element vertex {len(rec)}\n"
    header += "".join(f"property {'float' if t == '<f4' else 'uchar'} {n}\n" for n, t in fields) + "end_header\n"
    atomic_write_bytes(path, header.encode("ascii") + rec.tobytes())
    return int(len(rec))
