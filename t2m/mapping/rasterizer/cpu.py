"""CPU backend: the C++ kernels of ``csrc/`` (projection, binning, compositing) and their autograd glue.

The extension is compiled on first use with ``torch.utils.cpp_extension.load``
(g++ and ninja; about 2–5 s: it includes only ``<ATen/Parallel.h>``) and
cached in a build directory, so later processes only load it. The build
directory is, in order of preference:

1. ``$T2M_CACHE_DIR/torch_extensions/<name>``;
2. ``$XDG_CACHE_HOME/t2m/torch_extensions/<name>`` (default ``~/.cache/t2m/...``);
3. ``<tempdir>/t2m-<user>/torch_extensions/<name>`` when the above is not writable.

``<name>`` carries a hash of the source, the compiler flags, the torch version
and the CPU's instruction-set flags (the code is built with ``-march=native``),
so a changed source, torch or machine builds afresh instead of loading a stale
or illegal binary. If the build or the load fails, one warning is logged and
:func:`load_extension` returns None; ``render`` then uses the reference backend.

The kernels are called through ctypes with raw pointers (a plain C ABI), which
keeps the build fast; the arguments are checked and made contiguous here.

Five sources: ``csrc/rasterize.cpp`` (tile binning, compositing forward and
backward), ``csrc/project.cpp`` (the fused EWA projection of
:mod:`.projection` and its hand-written backward, :func:`project_cpu`),
``csrc/deform.cpp`` (the anchor deformation of
:meth:`t2m.mapping.deformation.AnchorDeformation.deform` and its backward,
:func:`deform_cpu`), ``csrc/losses.cpp`` (the masked L1, :func:`masked_l1_cpu`) and
``csrc/regularise.cpp`` (the deformation terms, :func:`deform_terms_cpu`); ``csrc/quat.h``
is shared by the projection and the deformation terms.
"""

from __future__ import annotations

import ctypes
import getpass
import hashlib
import logging
import os
import tempfile
import threading
from pathlib import Path
from typing import Any

import torch
from torch.autograd.function import once_differentiable

from t2m.mapping.rasterizer.binning import TILE_SIZE, TileBins
from t2m.mapping.rasterizer.projection import (
    ALPHA_MAX,
    ALPHA_MIN,
    DEPTH_ALPHA_MIN,
    FRUSTUM_MARGIN,
    LOWPASS_PX2,
    SIGMA_RADIUS,
    T_MIN,
    Projection,
)

__all__ = ["NUM_FEATURES", "load_extension", "extension_error", "composite_cpu", "bin_gaussians_cpu",
           "project_cpu", "deform_cpu", "deform_terms_cpu", "masked_l1_cpu"]

logger = logging.getLogger(__name__)

_SOURCES = tuple(Path(__file__).with_name("csrc") / f
                 for f in ("rasterize.cpp", "project.cpp", "deform.cpp", "losses.cpp", "regularise.cpp"))
# included by the sources (hashed with them, so a changed header builds afresh)
_HEADERS = (Path(__file__).with_name("csrc") / "quat.h",)
_ABI_VERSION = 6
# Features composited per Gaussian: R, G, B and camera depth (fixed in the C++ code).
NUM_FEATURES = 4
_CFLAGS = ["-O3", "-march=native", "-mprefer-vector-width=512", "-ffast-math", "-fopenmp", "-DNDEBUG"]
# -fopenmp links libgomp.so.1, which resolves to the copy torch has already
# loaded, so the kernels share torch's OpenMP thread pool. -ffast-math is a
# compile flag only: linked, it would set flush-to-zero for the whole process.
_LDFLAGS = ["-fopenmp"]

_lock = threading.Lock()
_state: dict[str, Any] = {"lib": None, "tried": False, "error": None}


def _cpu_signature() -> str:
    """The CPU's instruction-set flags (what -march=native depends on)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform
    return platform.processor() or platform.machine()


def _extension_name() -> str:
    h = hashlib.sha1()
    for part in (*(src.read_bytes() for src in _SOURCES + _HEADERS), " ".join(_CFLAGS + _LDFLAGS).encode(),
                 torch.__version__.encode(), _cpu_signature().encode()):
        h.update(part)
        h.update(b"\0")
    return f"t2m_rasterize_{h.hexdigest()[:12]}"


def _writable_dir(path: Path) -> bool:
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
        return True
    except OSError:
        return False


def build_directory() -> Path:
    """Where the extension is (or will be) built and cached."""
    name = _extension_name()
    candidates = []
    if os.environ.get("T2M_CACHE_DIR"):
        candidates.append(Path(os.environ["T2M_CACHE_DIR"]))
    xdg = os.environ.get("XDG_CACHE_HOME")
    candidates.append((Path(xdg) if xdg else Path.home() / ".cache") / "t2m")
    try:
        user = getpass.getuser()
    except Exception:  # no user database entry (some containers)
        user = str(os.getuid()) if hasattr(os, "getuid") else "user"
    candidates.append(Path(tempfile.gettempdir()) / f"t2m-{user}")
    for base in candidates:
        d = base / "torch_extensions" / name
        if _writable_dir(d):
            return d
    raise OSError("no writable cache directory for the rasterizer extension "
                  f"(tried {', '.join(str(c) for c in candidates)})")


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    ptr, i64, i32, f64 = ctypes.c_void_p, ctypes.c_int64, ctypes.c_int32, ctypes.c_double
    scene = [ptr] * 7 + [i64, i32, i32, f64, f64, f64, f64, ptr, i32]
    for suffix in ("f32", "f64"):
        fwd = getattr(lib, f"t2m_raster_forward_{suffix}")  # the pixel mask after the background
        fwd.argtypes, fwd.restype = scene[:-1] + [ptr, i32] + [ptr] * 6, ctypes.c_int
        bwd = getattr(lib, f"t2m_raster_backward_{suffix}")
        bwd.argtypes, bwd.restype = scene + [ptr] * 14, ctypes.c_int
        pfwd = getattr(lib, f"t2m_project_forward_{suffix}")
        pfwd.argtypes, pfwd.restype = [ptr] * 6 + [i64, i32, i32] + [f64] * 5 + [ptr] * 6, ctypes.c_int
        pbwd = getattr(lib, f"t2m_project_backward_{suffix}")
        pbwd.argtypes, pbwd.restype = [ptr] * 6 + [i64, i32, i32] + [f64] * 5 + [i32] + [ptr] * 9, ctypes.c_int
        dfwd = getattr(lib, f"t2m_deform_forward_{suffix}")
        dfwd.argtypes, dfwd.restype = [ptr] * 6 + [i64, i32, ptr, ptr], ctypes.c_int
        dbwd = getattr(lib, f"t2m_deform_backward_{suffix}")
        dbwd.argtypes, dbwd.restype = [ptr] * 4 + [i64, i32, i64, i32] + [ptr] * 4, ctypes.c_int
        bins = getattr(lib, f"t2m_raster_bin_{suffix}")
        bins.argtypes, bins.restype = [ptr] * 3 + [i64, i32, i32, ptr, ptr], ctypes.c_int
        l1 = getattr(lib, f"t2m_masked_l1_{suffix}")
        l1.argtypes, l1.restype = [ptr] * 3 + [i64, i32, i32] + [ptr] * 3, ctypes.c_int
        tf = getattr(lib, f"t2m_deform_terms_forward_{suffix}")
        tf.argtypes, tf.restype = [ptr] * 8 + [i64, i32, ptr], ctypes.c_int
        tb = getattr(lib, f"t2m_deform_terms_backward_{suffix}")
        tb.argtypes, tb.restype = [ptr] * 8 + [i64, i32] + [ptr] * 3, ctypes.c_int
    lib.t2m_raster_count_pairs.argtypes, lib.t2m_raster_count_pairs.restype = [ptr, ptr, i64], i64
    for fn in ("abi_version", "tile_size", "num_features", "grad_slots"):
        getattr(lib, f"t2m_raster_{fn}").restype = ctypes.c_int
    got = (lib.t2m_raster_abi_version(), lib.t2m_raster_tile_size(), lib.t2m_raster_num_features())
    want = (_ABI_VERSION, TILE_SIZE, NUM_FEATURES)
    if got != want:
        raise RuntimeError(f"extension reports (abi, tile, features) = {got}, expected {want}")
    return lib


def load_extension() -> ctypes.CDLL | None:
    """Build (first call per machine) and load the C++ kernels; None if impossible.

    Thread-safe; tried once per process. A failure is logged once as a warning
    and kept in :func:`extension_error`.
    """
    if _state["tried"]:
        return _state["lib"]
    with _lock:
        if _state["tried"]:
            return _state["lib"]
        try:
            from torch.utils.cpp_extension import load
            build_dir = build_directory()
            # copies: cpp_extension appends to the flag lists it is given
            path = load(name=build_dir.name, sources=[str(src) for src in _SOURCES], extra_cflags=list(_CFLAGS),
                        extra_ldflags=list(_LDFLAGS), build_directory=str(build_dir),
                        is_python_module=False, verbose=False)
            _state["lib"] = _bind(ctypes.CDLL(str(path)))
        except Exception as exc:  # no compiler, no ninja, read-only disk, ...
            _state["error"] = f"{type(exc).__name__}: {exc}".strip()
            logger.warning("t2m: the C++ rasterizer could not be built or loaded (%s); "
                           "using the slower pure-torch reference backend",
                           _state["error"].splitlines()[0][:500])
        _state["tried"] = True
    return _state["lib"]


def extension_error() -> str | None:
    """Why the extension is unavailable (None if it loaded or was not tried)."""
    return _state["error"]


def _p(t: torch.Tensor | None) -> ctypes.c_void_p | None:
    return None if t is None else ctypes.c_void_p(t.data_ptr())


def _sum_chunks(per_chunk: torch.Tensor) -> torch.Tensor:
    """The sum over dim 0 of per-thread-chunk partial sums, in chunk order (bitwise reproducible for a
    given thread count, unlike ``sum(0)``'s reduction order)."""
    total = per_chunk[0].clone()
    for c in range(1, per_chunk.shape[0]):
        total += per_chunk[c]
    return total


class _CompositeCPU(torch.autograd.Function):
    """Forward and backward compositing by the C++ kernels (CPU tensors only).

    Returns rgb (with the background), depth (normalised by alpha), alpha and the
    depth sum, as :func:`~t2m.mapping.rasterizer.render` does; the background and
    the normalisation run inside the kernels, forward and backward, so the
    autograd graph holds no per-pixel ops after the compositing (at 640×480
    those took ≈ 1 ms each way per op). Colours and depths enter as two arrays
    and their gradients leave as two (no concatenation in the graph), and the
    kernel sums its per-thread scratch into one contiguous gradient per input.
    """

    @staticmethod
    def forward(ctx: Any, means2d: torch.Tensor, conics: torch.Tensor, opacity: torch.Tensor,
                colors: torch.Tensor, depths: torch.Tensor, background: torch.Tensor | None,
                offsets: torch.Tensor, gauss_ids: torch.Tensor, width: int, height: int,
                pixel_mask: torch.Tensor | None) -> tuple[torch.Tensor, ...]:
        ctx.set_materialize_grads(False)  # unused outputs: null gradients, not zero images
        lib = _state["lib"]
        dt = means2d.dtype
        means2d, conics, opacity, colors, depths = (x.detach().to(dt).contiguous()
                                                    for x in (means2d, conics, opacity, colors, depths))
        bg = None if background is None else background.detach().to(dt).contiguous()
        offsets, gauss_ids = offsets.contiguous(), gauss_ids.contiguous()
        mask = None if pixel_mask is None else pixel_mask.contiguous().view(torch.uint8)
        rgb = torch.empty(height, width, 3, dtype=dt)
        depth, alpha, depth_sum, t_final = (torch.empty(height, width, dtype=dt) for _ in range(4))
        last = torch.empty(height, width, dtype=torch.int32)
        fn = lib.t2m_raster_forward_f32 if dt == torch.float32 else lib.t2m_raster_forward_f64
        rc = fn(_p(means2d), _p(conics), _p(opacity), _p(colors), _p(depths), _p(offsets), _p(gauss_ids),
                means2d.shape[0], width, height, ALPHA_MIN, ALPHA_MAX, T_MIN, DEPTH_ALPHA_MIN, _p(bg), _p(mask),
                torch.get_num_threads(), _p(rgb), _p(depth), _p(alpha), _p(depth_sum), _p(t_final), _p(last))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ forward failed")
        ctx.save_for_backward(means2d, conics, opacity, colors, depths, bg, offsets, gauss_ids, t_final,
                              depth_sum, last)
        ctx.size = (width, height)
        return rgb, depth, alpha, depth_sum

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g_rgb: torch.Tensor | None, g_depth: torch.Tensor | None,
                 g_alpha: torch.Tensor | None, g_depth_sum: torch.Tensor | None) -> tuple:
        means2d, conics, opacity, colors, depths, bg, offsets, gauss_ids, t_final, depth_sum, last = ctx.saved_tensors
        lib = _state["lib"]
        width, height = ctx.size
        dt, n = means2d.dtype, means2d.shape[0]
        # contiguous copies where needed (e.g. the expanded gradient of a .sum()), kept alive over the call
        g_rgb, g_depth, g_alpha, g_depth_sum = (None if g is None else g.to(dt).contiguous()
                                                for g in (g_rgb, g_depth, g_alpha, g_depth_sum))
        n_chunks = torch.get_num_threads()
        scratch = torch.empty(n_chunks, n, lib.t2m_raster_grad_slots(), dtype=dt)  # zeroed by the kernel
        g_m2, g_con, g_col = torch.empty(n, 2, dtype=dt), torch.empty(n, 3, dtype=dt), torch.empty(n, 3, dtype=dt)
        g_op, g_dep = torch.empty(n, dtype=dt), torch.empty(n, dtype=dt)
        g_bg = torch.zeros(n_chunks, 3, dtype=torch.float64) if bg is not None and ctx.needs_input_grad[5] else None
        fn = lib.t2m_raster_backward_f32 if dt == torch.float32 else lib.t2m_raster_backward_f64
        rc = fn(_p(means2d), _p(conics), _p(opacity), _p(colors), _p(depths), _p(offsets), _p(gauss_ids),
                n, width, height, ALPHA_MIN, ALPHA_MAX, T_MIN, DEPTH_ALPHA_MIN, _p(bg), n_chunks,
                _p(g_rgb), _p(g_depth), _p(g_alpha), _p(g_depth_sum), _p(t_final), _p(depth_sum), _p(last),
                _p(scratch), _p(g_m2), _p(g_con), _p(g_op), _p(g_col), _p(g_dep), _p(g_bg))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ backward failed")
        if g_bg is not None:
            g_bg = _sum_chunks(g_bg).to(dt)
        return g_m2, g_con, g_op, g_col, g_dep, g_bg, None, None, None, None, None


@torch.no_grad()
def bin_gaussians_cpu(depth: torch.Tensor, radii: torch.Tensor, rect: torch.Tensor,
                      width: int, height: int) -> TileBins:
    """:func:`~t2m.mapping.rasterizer.binning.bin_gaussians` by a C++ radix and counting sort.

    Same lists, same order (depth order within a tile, ties by index), without
    the sort of all pairs: the visible Gaussians are ordered by depth with a radix
    sort (stable), then dealt to their tiles (60 k Gaussians at 640×480: 3.6 ms,
    9.5 ms with ``torch.argsort``); CPU tensors only.
    """
    lib = _state["lib"]
    if lib is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    tiles_x = (width + TILE_SIZE - 1) // TILE_SIZE
    tiles_y = (height + TILE_SIZE - 1) // TILE_SIZE
    rect = rect.contiguous()
    radii = radii.to(torch.int32).contiguous()
    n_pairs = lib.t2m_raster_count_pairs(_p(rect), _p(radii), radii.shape[0])
    depth = depth.detach().to(torch.float64 if depth.dtype == torch.float64 else torch.float32).contiguous()
    offsets = torch.empty(tiles_x * tiles_y + 1, dtype=torch.int32)
    ids = torch.empty(n_pairs, dtype=torch.int32)
    fn = lib.t2m_raster_bin_f32 if depth.dtype == torch.float32 else lib.t2m_raster_bin_f64
    rc = fn(_p(depth), _p(rect), _p(radii), depth.shape[0], tiles_x, tiles_x * tiles_y, _p(offsets), _p(ids))
    if rc != 0:
        raise RuntimeError("t2m rasterizer: C++ binning failed")
    return TileBins(offsets, ids, tiles_x, tiles_y)


def composite_cpu(means2d: torch.Tensor, conics: torch.Tensor, opacity: torch.Tensor,
                  colors: torch.Tensor, depths: torch.Tensor, background: torch.Tensor | None, bins: TileBins,
                  width: int, height: int, pixel_mask: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Composite with the C++ kernels: ``(rgb, depth, alpha, depth_sum)`` as in ``RenderResult``.

    ``colors`` (N, 3) RGB and ``depths`` (N,) camera depth are the composited
    features; ``background`` (3,) or None (black). The compositing itself is
    that of ``composite_reference`` on ``cat([colors, depths[:, None]], 1)``.
    ``pixel_mask`` (H, W) bool or None: pixels outside it are not composited
    (background, alpha 0, depth 0; no gradient), and tiles and tile rows without
    a pixel in it cost nothing, forward and backward.
    Needs :func:`load_extension` to have succeeded and CPU tensors.
    """
    if _state["lib"] is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    return _CompositeCPU.apply(means2d, conics, opacity, colors, depths, background, bins.offsets,
                               bins.gauss_ids, width, height, pixel_mask)


class _ProjectCPU(torch.autograd.Function):
    """The fused projection (``csrc/project.cpp``): forward and hand-written backward, CPU tensors only.

    Differentiable outputs means2d, conics, opacity, depth; radii and rect carry
    no gradient. Gradients go to means, quats, log-scales, opacity logits and
    the pose ``T_c_w`` (its rotation and translation blocks); ``K`` is a constant.
    """

    @staticmethod
    def forward(ctx: Any, means: torch.Tensor, quats: torch.Tensor, log_scales: torch.Tensor,
                opacity_logits: torch.Tensor, T_c_w: torch.Tensor, K: torch.Tensor, width: int, height: int,
                near: float) -> tuple[torch.Tensor, ...]:
        lib = _state["lib"]
        dt, n = means.dtype, means.shape[0]
        means, quats, log_scales, opacity_logits, T_c_w, K = (
            x.detach().contiguous() for x in (means, quats, log_scales, opacity_logits, T_c_w, K))
        means2d = torch.empty(n, 2, dtype=dt)
        conics = torch.empty(n, 3, dtype=dt)
        opacity = torch.empty(n, dtype=dt)
        depth = torch.empty(n, dtype=dt)
        radii = torch.empty(n, dtype=torch.int32)
        rect = torch.empty(n, 4, dtype=torch.int64)
        fn = lib.t2m_project_forward_f32 if dt == torch.float32 else lib.t2m_project_forward_f64
        rc = fn(_p(means), _p(quats), _p(log_scales), _p(opacity_logits), _p(T_c_w), _p(K), n, width, height,
                near, LOWPASS_PX2, SIGMA_RADIUS, FRUSTUM_MARGIN, ALPHA_MIN,
                _p(means2d), _p(conics), _p(opacity), _p(depth), _p(radii), _p(rect))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ projection failed")
        ctx.save_for_backward(means, quats, log_scales, opacity_logits, T_c_w, K)
        ctx.size = (width, height, near)
        ctx.mark_non_differentiable(radii, rect)
        return means2d, conics, opacity, depth, radii, rect

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g_m2: torch.Tensor | None, g_con: torch.Tensor | None, g_op: torch.Tensor | None,
                 g_dep: torch.Tensor | None, _g_radii: Any, _g_rect: Any) -> tuple:
        means, quats, log_scales, logits, T_c_w, K = ctx.saved_tensors
        lib = _state["lib"]
        width, height, near = ctx.size
        dt, n = means.dtype, means.shape[0]

        def grad(g: torch.Tensor | None, *shape: int) -> torch.Tensor:
            return torch.zeros(*shape, dtype=dt) if g is None else g.to(dt).contiguous()

        g_m2, g_con, g_op, g_dep = grad(g_m2, n, 2), grad(g_con, n, 3), grad(g_op, n), grad(g_dep, n)
        n_chunks = max(1, min(torch.get_num_threads(), n))
        g_means, g_ls = torch.empty(n, 3, dtype=dt), torch.empty(n, 3, dtype=dt)
        g_quats, g_logits = torch.empty(n, 4, dtype=dt), torch.empty(n, dtype=dt)
        pose = torch.empty(n_chunks, 12, dtype=torch.float64)
        fn = lib.t2m_project_backward_f32 if dt == torch.float32 else lib.t2m_project_backward_f64
        rc = fn(_p(means), _p(quats), _p(log_scales), _p(logits), _p(T_c_w), _p(K), n, width, height,
                near, LOWPASS_PX2, SIGMA_RADIUS, FRUSTUM_MARGIN, ALPHA_MIN, n_chunks,
                _p(g_m2), _p(g_con), _p(g_op), _p(g_dep), _p(g_means), _p(g_quats), _p(g_ls), _p(g_logits),
                _p(pose))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ projection backward failed")
        g_T = None
        if ctx.needs_input_grad[4]:
            total = _sum_chunks(pose)
            g_T = torch.zeros(4, 4, dtype=dt)
            g_T[:3, :3] = total[:9].view(3, 3).to(dt)
            g_T[:3, 3] = total[9:].to(dt)
        return g_means, g_quats, g_ls, g_logits, g_T, None, None, None, None


def project_cpu(means: torch.Tensor, quats_wxyz: torch.Tensor, log_scales: torch.Tensor,
                opacity_logits: torch.Tensor, K: torch.Tensor, T_c_w: torch.Tensor, width: int, height: int,
                near: float) -> Projection:
    """:func:`~t2m.mapping.rasterizer.projection.project_gaussians` by the fused C++ kernel.

    Same contract and arithmetic (inputs checked by ``render``), one pass over
    the Gaussians forward and one backward instead of ~60 autograd ops. Needs
    :func:`load_extension`, CPU tensors and a ``K`` that does not require grad.
    """
    if _state["lib"] is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    means2d, conics, opacity, depth, radii, rect = _ProjectCPU.apply(
        means, quats_wxyz, log_scales, opacity_logits, T_c_w, K, int(width), int(height), float(near))
    return Projection(means2d=means2d, conics=conics, opacity=opacity, depth=depth, radii=radii, rect=rect)


class _DeformCPU(torch.autograd.Function):
    """The fused anchor deformation (``csrc/deform.cpp``); neighbour indices and weights are constants."""

    @staticmethod
    def forward(ctx: Any, means: torch.Tensor, quats: torch.Tensor, translation: torch.Tensor,
                dquat: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        lib = _state["lib"]
        dt, n = means.dtype, means.shape[0]
        means, quats, translation, dquat, w = (x.detach().contiguous()
                                               for x in (means, quats, translation, dquat, w))
        idx = idx.to(torch.int64).contiguous()
        means_out, quats_out = torch.empty(n, 3, dtype=dt), torch.empty(n, 4, dtype=dt)
        fn = lib.t2m_deform_forward_f32 if dt == torch.float32 else lib.t2m_deform_forward_f64
        rc = fn(_p(means), _p(quats), _p(translation), _p(dquat), _p(idx), _p(w), n, idx.shape[1],
                _p(means_out), _p(quats_out))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ deformation failed")
        ctx.save_for_backward(quats, dquat, idx, w)
        ctx.m = translation.shape[0]
        return means_out, quats_out

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g_means: torch.Tensor | None, g_quats: torch.Tensor | None) -> tuple:
        quats, dquat, idx, w = ctx.saved_tensors
        lib = _state["lib"]
        dt, n, m = quats.dtype, quats.shape[0], ctx.m
        g_means = torch.zeros(n, 3, dtype=dt) if g_means is None else g_means.to(dt).contiguous()
        g_quats_out = torch.zeros(n, 4, dtype=dt) if g_quats is None else g_quats.to(dt).contiguous()
        n_chunks = max(1, min(torch.get_num_threads(), n))
        g_q = torch.empty(n, 4, dtype=dt)
        acc = torch.empty(n_chunks, m, 7, dtype=torch.float64)
        fn = lib.t2m_deform_backward_f32 if dt == torch.float32 else lib.t2m_deform_backward_f64
        rc = fn(_p(quats), _p(dquat), _p(idx), _p(w), n, idx.shape[1], m, n_chunks, _p(g_means), _p(g_quats_out),
                _p(g_q), _p(acc))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ deformation backward failed")
        total = _sum_chunks(acc).to(dt)
        return g_means, g_q, total[:, :3].contiguous(), total[:, 3:].contiguous(), None, None


# The mapper's deformation uses deform_cpu where it can (fused_deform_ok); off, the torch ops
# (tools/bench_mapper.py --only profile times both). Not a user setting.
FUSED_DEFORM = {"on": True}


def _fused_ok(variables: tuple[torch.Tensor, ...], constants: tuple[torch.Tensor, ...]) -> bool:
    """The fused deformation kernels apply: switched on, CPU tensors, the variables of one float dtype,
    the constants without grad, the extension loaded."""
    dt = variables[0].dtype
    return (FUSED_DEFORM["on"] and dt in (torch.float32, torch.float64)
            and all(t.device.type == "cpu" for t in variables + constants)
            and all(t.dtype == dt for t in variables) and not any(t.requires_grad for t in constants)
            and load_extension() is not None)


def fused_deform_ok(means: torch.Tensor, quats: torch.Tensor, translation: torch.Tensor, dquat: torch.Tensor,
                    w: torch.Tensor) -> bool:
    """Whether :func:`deform_cpu` can do this deformation: CPU tensors of one float dtype, constant weights."""
    return w.dtype == means.dtype and _fused_ok((means, quats, translation, dquat), (w,))


def deform_cpu(means: torch.Tensor, quats: torch.Tensor, translation: torch.Tensor, dquat: torch.Tensor,
               idx: torch.Tensor, w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(means', quats')`` of :meth:`~t2m.mapping.deformation.AnchorDeformation.deform` by the C++ kernel.

    ``x' = x + Σ_k w_k t[idx_k]``, ``q' = normalize(1 + Σ_k w_k Δq[idx_k]) ⊗ q`` (paper eqs. 4-5), one
    pass forward and one backward instead of two gathers, their scatters and the ~30 ops of the
    quaternion product. CPU tensors of one dtype; ``idx`` (N, k) int64 and ``w`` (N, k) without grad.
    """
    if _state["lib"] is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    return _DeformCPU.apply(means, quats, translation, dquat, idx, w)


class _DeformTermsCPU(torch.autograd.Function):
    """The deformation terms (``csrc/regularise.cpp``): (rigid, iso, rot) from the anchors' translation and
    Δq; anchors, the frame-start state, the graph and its weights are constants."""

    @staticmethod
    def forward(ctx: Any, translation: torch.Tensor, dquat: torch.Tensor, anchors: torch.Tensor, p0: torch.Tensor,
                R0: torch.Tensor, idx: torch.Tensor, w: torch.Tensor, d_rest: torch.Tensor) -> torch.Tensor:
        lib = _state["lib"]
        dt = translation.dtype
        args = [x.detach().to(dt).contiguous() for x in (anchors, translation, dquat, p0, R0)]
        idx = idx.to(torch.int64).contiguous()
        w, d_rest = (x.detach().to(dt).contiguous() for x in (w, d_rest))
        out = torch.empty(3, dtype=torch.float64)
        fn = lib.t2m_deform_terms_forward_f32 if dt == torch.float32 else lib.t2m_deform_terms_forward_f64
        rc = fn(*(_p(x) for x in args), _p(idx), _p(w), _p(d_rest), idx.shape[0], idx.shape[1], _p(out))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ deformation terms failed")
        ctx.save_for_backward(*args, idx, w, d_rest)
        return out.to(dt)

    @staticmethod
    @once_differentiable
    def backward(ctx: Any, g: torch.Tensor) -> tuple:
        anchors, translation, dquat, p0, R0, idx, w, d_rest = ctx.saved_tensors
        lib = _state["lib"]
        dt = translation.dtype
        g = g.detach().to(torch.float64).contiguous()
        g_t, g_dq = torch.empty_like(translation), torch.empty_like(dquat)
        fn = lib.t2m_deform_terms_backward_f32 if dt == torch.float32 else lib.t2m_deform_terms_backward_f64
        rc = fn(_p(anchors), _p(translation), _p(dquat), _p(p0), _p(R0), _p(idx), _p(w), _p(d_rest),
                idx.shape[0], idx.shape[1], _p(g), _p(g_t), _p(g_dq))
        if rc != 0:
            raise RuntimeError("t2m rasterizer: C++ deformation terms backward failed")
        return g_t, g_dq, None, None, None, None, None, None


def fused_terms_ok(translation: torch.Tensor, dquat: torch.Tensor, *constants: torch.Tensor) -> bool:
    """Whether :func:`deform_terms_cpu` can compute these terms: CPU tensors of one float dtype, constants
    without grad, at least two anchors."""
    return translation.shape[0] >= 2 and _fused_ok((translation, dquat), constants)


def deform_terms_cpu(translation: torch.Tensor, dquat: torch.Tensor, anchors: torch.Tensor, p0: torch.Tensor,
                     R0: torch.Tensor, idx: torch.Tensor, w: torch.Tensor, d_rest: torch.Tensor) -> torch.Tensor:
    """(3,) ``[rigid, iso, rot]`` of :func:`~t2m.mapping.losses.rigidity_loss`, ``isometry_loss`` and
    ``rotation_loss`` of the anchors at ``anchors + translation`` with rotations
    ``normalize((1, 0, 0, 0) + dquat)``, relative to ``p0`` (M, 3) and ``R0`` (M, 3, 3); one C++ pass
    each way instead of ~60 small torch ops (≈ 2 ms per mapper iteration, nearly all per-op overhead).
    Differentiable in ``translation`` (M, 3) and ``dquat`` (M, 4); ``idx``, ``w``, ``d_rest`` (M, k)."""
    if _state["lib"] is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    return _DeformTermsCPU.apply(translation, dquat, anchors, p0, R0, idx, w, d_rest)


def masked_l1_cpu(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> tuple[float, int, torch.Tensor]:
    """``csrc/losses.cpp``: the masked L1's sum, its pixel count and ``sign(pred − target) · mask``.

    ``pred`` and ``target`` (H, W) or (H, W, C) with C in (1, 3), one float dtype, CPU; ``mask``
    (H, W) bool. The sum over the masked pixels of ``|pred − target|`` over the channels, in
    double (fixed chunks and blocks: bitwise reproducible for a given thread count). Needs
    :func:`load_extension` to have succeeded.
    """
    lib = _state["lib"]
    if lib is None:
        raise RuntimeError("t2m rasterizer: the C++ extension is not loaded")
    dt = pred.dtype
    p, t = pred.detach().contiguous(), target.detach().to(dt).contiguous()
    m = mask.contiguous().view(torch.uint8)
    channels = 1 if pred.ndim == 2 else pred.shape[-1]
    n_pixels = m.numel()
    n_chunks = max(1, min(torch.get_num_threads(), n_pixels))
    sign_mask = torch.empty_like(p)
    sums = torch.empty(n_chunks, dtype=torch.float64)
    counts = torch.empty(n_chunks, dtype=torch.int64)
    fn = lib.t2m_masked_l1_f32 if dt == torch.float32 else lib.t2m_masked_l1_f64
    rc = fn(_p(p), _p(t), _p(m), n_pixels, channels, n_chunks, _p(sign_mask), _p(sums), _p(counts))
    if rc != 0:
        raise RuntimeError("t2m rasterizer: C++ masked L1 failed")
    return float(_sum_chunks(sums)), int(counts.sum()), sign_mask
