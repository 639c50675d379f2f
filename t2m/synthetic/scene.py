"""An analytic deforming tissue scene seen by a stereo endoscope, with exact ground truth.

Geometry (world frame = left camera of frame 0, OpenCV axes, metres):

* **Tissue**: a triangle mesh over a regular material grid (u, v) (metres,
  ``GRID_SPACING`` apart). The rest surface is the height field
  ``X0(u, v) = (u, v, distance + h(u, v))`` with a gentle curvature away from
  the camera and a few smooth bumps (``relief``), ``h(0, 0) = 0``. A material
  point inside a triangle is the barycentric combination of its triangle's
  (deformed) vertices, for rendering and for the ground-truth tracks alike,
  so the two agree exactly.
* **Texture**: an RGB albedo image over the material rectangle
  (:mod:`t2m.synthetic.texture`), sampled bilinearly at the material (u, v) of
  each hit, times a view-independent diffuse term with a world-fixed light
  (``shading``): left and right views see the same colour at a surface point.
* **Tool** (``deform = tool``): a cylinder (instrument shaft, grey) whose tip
  sits in a Gaussian dent of the tissue and whose shaft leaves through the
  right image edge. It is the second geometry of the ray-casting scene.
* **Cameras**: one ray per pixel centre (integer coordinates), through the
  exact inverse of the lens model when ``distort`` is set. Depth is the z of
  the first hit in the camera frame (not the ray length), 0 where nothing is
  hit. With ``distort`` the ground truth refers to the *raw* (distorted,
  unrectified) left camera.

Example:
    >>> from t2m.config import SynthConfig
    >>> scene = SyntheticScene(SynthConfig(frames=3, width=64, height=48))
    >>> frame = scene.render(0)
    >>> frame.left.shape, frame.depth_left.dtype
    ((48, 64, 3), dtype('float32'))
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from t2m.config import DEFORM_MODES, MOTION_MODES, SynthConfig
from t2m.errors import InputError
from t2m.geometry.rig import StereoCalibration
from t2m.synthetic import motion as mo
from t2m.synthetic.texture import make_tissue_texture, sample_texture

GRID_SPACING = 0.001  # m between tissue mesh vertices (the dent sigma spans 8 of them)
CURVATURE = 3.0  # 1/m, the rest surface bends away from the camera (radius ~33 cm)
RELIEF_WAVELENGTHS = (0.08, 0.055, 0.04)  # m, wavelengths of the smooth bumps (slopes <~ 0.6)
TEXTURE_OVERSAMPLE = 2.5  # texels per screen pixel at rest (bilinear texture lookup stays accurate)
PATCH_MARGIN = 0.006  # m of tissue beyond the farthest ray footprint the camera can reach
PATCH_PATH_LENGTH = 0.15  # m of camera path the patch always covers (250 moving frames at 0.6 mm)
PATCH_PATH_STEP = 0.0005  # m between the poses sampled to size the patch
MAX_TEXTURE_SIDE = 4096  # texels; larger images lower the oversampling instead
LIGHT_DIR_W = np.array([0.25, -0.35, -1.0]) / np.linalg.norm([0.25, -0.35, -1.0])  # towards the light, world
DENT_CENTER_UV = np.array([0.012, 0.006])  # m, material point under the tool tip (right of centre)
TOOL_RADIUS = 0.004  # m, an 8 mm instrument shaft
TOOL_LENGTH = 0.09  # m, long enough to leave the view
TOOL_DIR_W = np.array([0.85, -0.3, -0.45]) / np.linalg.norm([0.85, -0.3, -0.45])  # tip -> shaft, world
TOOL_RGB = np.array([0.62, 0.64, 0.68], dtype=np.float32)  # brushed steel grey
TOOL_TIP_RGB = np.array([0.30, 0.31, 0.33], dtype=np.float32)  # dark jaws at the tip
TOOL_TIP_LENGTH = 0.008  # m of dark jaws from the tip
TOOL_SHADING = 0.6  # strength of the diffuse term on the tool (rounder look)
TOOL_RESOLUTION = 96  # cylinder facets (silhouette error < 0.05 px at 320x256)
# Lens model of the --distort rig: OpenCV (k1, k2, p1, p2, k3) per camera.
DIST_LEFT = np.array([-0.12, 0.05, 0.0012, -0.0008, 0.0])
DIST_RIGHT = np.array([-0.10, 0.04, -0.0006, 0.0010, 0.0])
RIG_ROTVEC_DEG = np.array([0.4, -0.8, 0.3])  # left->right rotation of the --distort rig (~0.94 deg)
RIGHT_FOCAL_SCALE = 1.004  # right focal length / left focal length (--distort)
RIGHT_PRINCIPAL_SHIFT_PX = np.array([1.5, -1.0])  # right (cx, cy) - left, px at 320x256 (--distort)
UNDISTORT_TOL = 1e-13  # normalised-coordinate residual of the ray inversion
VISIBILITY_TOL = 1e-5  # relative ray-length tolerance for "the track point is the first hit"

TISSUE_ID = 0  # geometry id of the tissue in the ray-casting scene
TOOL_ID = 1  # geometry id of the tool


def _check_cfg(cfg: SynthConfig) -> None:
    if cfg.deform not in DEFORM_MODES:
        raise InputError(f"synth.deform: expected one of {DEFORM_MODES}, got {cfg.deform!r}")
    if cfg.motion not in MOTION_MODES:
        raise InputError(f"synth.motion: expected one of {MOTION_MODES}, got {cfg.motion!r}")
    if cfg.frames < 1 or cfg.width < 16 or cfg.height < 16:
        raise InputError(f"synth: need frames >= 1 and a size of at least 16x16, "
                         f"got {cfg.frames}, {cfg.width}x{cfg.height}")


def distort_normalized(xy: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Apply the OpenCV lens model to normalised coordinates.

    Args:
        xy: (..., 2) float64 undistorted normalised coordinates (x/z, y/z).
        dist: (5,) ``k1 k2 p1 p2 k3``.

    Returns:
        (..., 2) float64 distorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = (float(v) for v in np.resize(np.asarray(dist, np.float64), 5))
    x, y = xy[..., 0], xy[..., 1]
    r2 = x * x + y * y
    radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
    yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
    return np.stack([xd, yd], axis=-1)


def undistort_normalized(xy_d: np.ndarray, dist: np.ndarray, iters: int = 50) -> np.ndarray:
    """Invert :func:`distort_normalized` by Newton's method (residual < ``UNDISTORT_TOL``).

    Args:
        xy_d: (..., 2) float64 distorted normalised coordinates.
        dist: (5,) ``k1 k2 p1 p2 k3``.

    Returns:
        (..., 2) float64 undistorted normalised coordinates.
    """
    k1, k2, p1, p2, k3 = (float(v) for v in np.resize(np.asarray(dist, np.float64), 5))
    xy = np.array(xy_d, dtype=np.float64, copy=True)
    for _ in range(iters):
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        res = distort_normalized(xy, dist) - xy_d
        # Jacobian of the distortion, d(xd, yd) / d(x, y)
        j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
        j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j21 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y
        j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
        det = j11 * j22 - j12 * j21
        xy[..., 0] = x - (j22 * res[..., 0] - j12 * res[..., 1]) / det
        xy[..., 1] = y - (-j21 * res[..., 0] + j11 * res[..., 1]) / det
        if np.max(np.abs(res)) < UNDISTORT_TOL:
            break
    res = distort_normalized(xy, dist) - xy_d
    if not np.all(np.abs(res) < 1e3 * UNDISTORT_TOL):
        raise InputError("undistort_normalized: the lens model is not invertible over the image")
    return xy


def make_rig(cfg: SynthConfig) -> StereoCalibration:
    """Intrinsics from the field of view; rectified rig, or the ``distort`` one.

    ``fx = fy = (W / 2) / tan(fov_x / 2)``, ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``
    (pixel centres at integer coordinates). Rectified: ``R = I``,
    ``T = (-baseline, 0, 0)``, same K, no distortion. ``distort``: the lens
    models ``DIST_LEFT`` / ``DIST_RIGHT``, a right K with a 0.4 % longer focal
    length and a shifted principal point, and ``R = exp(RIG_ROTVEC_DEG)`` with the
    right optical centre at ``(baseline, 0, 0)`` in the left camera.
    """
    W, H = cfg.width, cfg.height
    f = (W / 2.0) / np.tan(np.deg2rad(cfg.fov_x_deg) / 2.0)
    K = np.array([[f, 0.0, (W - 1) / 2.0], [0.0, f, (H - 1) / 2.0], [0.0, 0.0, 1.0]])
    if not cfg.distort:
        return StereoCalibration((W, H), K, np.zeros(5), K.copy(), np.zeros(5), np.eye(3),
                                 np.array([-cfg.baseline, 0.0, 0.0]))
    K_r = K.copy()
    K_r[0, 0] *= RIGHT_FOCAL_SCALE
    K_r[1, 1] *= RIGHT_FOCAL_SCALE
    K_r[:2, 2] += RIGHT_PRINCIPAL_SHIFT_PX * (W / 320.0)
    R = Rotation.from_rotvec(np.deg2rad(RIG_ROTVEC_DEG)).as_matrix()
    C_r = np.array([cfg.baseline, 0.0, 0.0])  # right optical centre in the left camera
    return StereoCalibration((W, H), K, DIST_LEFT.copy(), K_r, DIST_RIGHT.copy(), R, -R @ C_r)


def pixel_rays(K: np.ndarray, dist: np.ndarray, width: int, height: int) -> np.ndarray:
    """Camera-frame ray directions through every pixel centre, scaled to z = 1.

    Args:
        K: (3, 3) intrinsics; dist: (5,) lens model (zeros: pinhole).

    Returns:
        (H, W, 3) float64; ``rays[y, x]`` projects exactly to pixel (x, y).
    """
    xs, ys = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    xy_d = np.stack([(xs - K[0, 2]) / K[0, 0], (ys - K[1, 2]) / K[1, 1]], axis=-1)
    xy = undistort_normalized(xy_d, dist) if np.any(dist != 0) else xy_d
    return np.concatenate([xy, np.ones((height, width, 1))], axis=-1)


@dataclass
class StereoFrame:
    """One rendered stereo frame (noise-free).

    Attributes:
        index: frame index t.
        left, right: (H, W, 3) float32 RGB in [0, 1].
        depth_left, depth_right: (H, W) float32 z in each camera, metres, 0 = no hit.
            Tool pixels carry the tool's depth.
        mask_left, mask_right: (H, W) bool, True where the first hit is tissue.
        T_w_c: (4, 4) float64 left camera pose; T_w_cr: right camera pose.
        uv_left: (H, W, 2) float64 material coordinates of the tissue hit, m (NaN elsewhere).
        tracks: per-frame GT tracks (see :meth:`SyntheticScene.track_frame`) when asked for.
    """

    index: int
    left: np.ndarray
    right: np.ndarray
    depth_left: np.ndarray
    depth_right: np.ndarray
    mask_left: np.ndarray
    mask_right: np.ndarray
    T_w_c: np.ndarray
    T_w_cr: np.ndarray
    uv_left: np.ndarray
    tracks: dict[str, np.ndarray] | None = None


class SyntheticScene:
    """The scene of one :class:`~t2m.config.SynthConfig`; everything per frame is a pure function of t.

    Heavy things (texture, mesh topology, pixel rays, the camera curve) are built
    once here; each frame only deforms the vertices and builds one ray-casting
    scene that serves both views and the track visibility.

    Args:
        cfg: the scene parameters (``t2m.config.SynthConfig``).
    """

    def __init__(self, cfg: SynthConfig):
        _check_cfg(cfg)
        self.cfg = dataclasses.replace(cfg)
        self.width, self.height, self.frames = cfg.width, cfg.height, cfg.frames
        self.rig = make_rig(cfg)
        self.K = self.rig.K_left
        # (H, W, 3) float32 pixel rays with z = 1 (float32 is what the ray caster takes).
        self.rays_left = pixel_rays(self.rig.K_left, self.rig.dist_left, self.width, self.height).astype(np.float32)
        self.rays_right = pixel_rays(self.rig.K_right, self.rig.dist_right, self.width, self.height).astype(np.float32)
        seed = int(cfg.seed)

        # Camera path: progress per frame, then poses. With a stride k, frame t is the time step k t of a
        # k-times longer sequence (camera and tissue move k times as far between frames).
        self.stride = int(cfg.stride)
        self.progress = mo.camera_progress(cfg.motion, (cfg.frames - 1) * self.stride + 1, cfg.speed,
                                           cfg.segment_frames)[::self.stride]
        self._path_length = max(PATCH_PATH_LENGTH, float(self.progress[-1]))
        self._curve = mo.CameraCurve(np.random.default_rng([seed, 3]), self._path_length)
        self._T_w_c = self._curve.poses(self.progress)
        self._T_w_c.setflags(write=False)

        # Rest surface relief: smooth bumps with seeded directions and phases.
        rng = np.random.default_rng([seed, 2])
        ang = rng.uniform(0, np.pi, len(RELIEF_WAVELENGTHS))
        self._relief_k = np.stack([np.cos(ang), np.sin(ang)], 1) * (2 * np.pi / np.array(RELIEF_WAVELENGTHS))[:, None]
        self._relief_phase = rng.uniform(0, 2 * np.pi, len(RELIEF_WAVELENGTHS))
        self._relief_amp = cfg.relief * np.array([1.0, 0.6, 0.35])
        self._breath_phase = np.random.default_rng([seed, 4]).uniform(0, 2 * np.pi, 2)

        # Material patch: the farthest ray footprint the camera can reach, plus a margin.
        self.patch = self._patch_extent()
        u0, u1, v0, v1 = self.patch
        self.grid_u = np.arange(int(np.ceil((u1 - u0) / GRID_SPACING)) + 1) * GRID_SPACING + u0
        self.grid_v = np.arange(int(np.ceil((v1 - v0) / GRID_SPACING)) + 1) * GRID_SPACING + v0
        nu, nv = len(self.grid_u), len(self.grid_v)
        uu, vv = np.meshgrid(self.grid_u, self.grid_v)  # (nv, nu): row i = v index, column j = u index
        self.vertex_uv = np.stack([uu, vv], -1).reshape(-1, 2)
        self.rest_vertices, self._normal0, self._tangent0 = self._rest_surface(self.vertex_uv)
        self.triangles = self._grid_triangles(nv, nu)
        self._tri_uv = self.vertex_uv[self.triangles]  # (F, 3, 2)

        # Texture over the material rectangle, texel size from the footprint at rest.
        self.footprint = cfg.distance / self.K[0, 0]  # m per pixel at rest
        oversample = min(TEXTURE_OVERSAMPLE, (MAX_TEXTURE_SIDE - 1) * self.footprint / max(u1 - u0, v1 - v0))
        self.texture_oversample = float(oversample)  # texels per pixel at rest
        self.texel = self.footprint / oversample
        tex_shape = (int(np.ceil((v1 - v0) / self.texel)) + 1, int(np.ceil((u1 - u0) / self.texel)) + 1)
        self.texture = make_tissue_texture(
            np.random.default_rng([seed, 1]), tex_shape, cfg.texture_wavelength_px * oversample
        )

        # Tool cylinder in its own frame: tip at the origin, shaft along +z.
        cyl = o3d.geometry.TriangleMesh.create_cylinder(TOOL_RADIUS, TOOL_LENGTH, TOOL_RESOLUTION, 1)
        self._tool_vertices = np.asarray(cyl.vertices) + np.array([0.0, 0.0, TOOL_LENGTH / 2])
        self._tool_triangles = np.asarray(cyl.triangles).astype(np.uint32)
        self._R_w_tool = _rotation_z_to(TOOL_DIR_W)

        self.track_uv = self._track_grid()

    # ------------------------------------------------------------------ geometry
    def _height(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Relief h(u, v) and its gradient; h(0, 0) = 0."""
        phase = uv @ self._relief_k.T + self._relief_phase  # (..., K)
        h = (0.5 * CURVATURE * np.sum(uv * uv, -1)
             + np.sum(self._relief_amp * (np.sin(phase) - np.sin(self._relief_phase)), -1))
        grad = CURVATURE * uv + (self._relief_amp * np.cos(phase)) @ self._relief_k
        return h, grad

    def _rest_surface(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rest positions, and the unit normal (towards the camera) and u-tangent of the
        *base* surface (the curvature without the bumps).

        Breathing and the dent move material along the base normal: the normal of the
        bumpy surface turns by up to ~0.07 rad per mm, and displacing along it would
        stretch the tissue by ~15 % per 2 mm of breathing; the base normal turns by
        ``CURVATURE`` (0.3 % strain per mm of displacement).
        """
        h, _ = self._height(uv)
        X0 = np.stack([uv[..., 0], uv[..., 1], self.cfg.distance + h], -1)
        g = CURVATURE * uv
        n = np.stack([g[..., 0], g[..., 1], -np.ones_like(h)], -1)  # towards the camera (-z)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        t = np.stack([np.ones_like(h), np.zeros_like(h), g[..., 0]], -1)
        t /= np.linalg.norm(t, axis=-1, keepdims=True)
        return X0, n, t

    def _patch_extent(self) -> tuple[float, float, float, float]:
        """Material rectangle that covers every view along the camera path.

        The border rays of both cameras, at poses every ``PATCH_PATH_STEP`` along
        the first ``max(PATCH_PATH_LENGTH, sequence length)`` metres of the curve
        (so the texture of a seed does not depend on the frame count of shorter
        sequences), are intersected with the farthest the surface can be: the base
        paraboloid pushed back by the bumps' range and the breathing amplitude.
        """
        cfg = self.cfg
        if cfg.motion == "static":
            poses = np.eye(4)[None]
        else:
            n = int(np.ceil(self._path_length / PATCH_PATH_STEP)) + 1
            poses = self._curve.poses(np.arange(n) * PATCH_PATH_STEP)
        T_l_r = np.linalg.inv(self.rig.T_right_left)
        D = cfg.distance + 2.0 * float(np.sum(self._relief_amp)) + cfg.breathing_amplitude
        k = CURVATURE
        reach = np.zeros(2)
        for rays, T_c in ((self.rays_left, np.eye(4)), (self.rays_right, T_l_r)):
            per = np.concatenate([rays[0], rays[-1], rays[:, 0], rays[:, -1]]).astype(np.float64)
            Tw = poses @ T_c  # (P, 4, 4) camera poses
            d = np.einsum("pij,mj->pmi", Tw[:, :3, :3], per)  # (P, M, 3)
            o = Tw[:, None, :3, 3]  # (P, 1, 3)
            # o + t d on z = D + k/2 |xy|^2: a t^2 + b t + c = 0, first positive root
            a2 = 0.5 * k * np.sum(d[..., :2] ** 2, -1)
            b = k * np.sum(o[..., :2] * d[..., :2], -1) - d[..., 2]
            c = 0.5 * k * np.sum(o[..., :2] ** 2, -1) + D - o[..., 2]
            disc = b * b - 4 * a2 * c
            if np.any(disc < 0):
                raise InputError(
                    f"synth: with fov_x_deg={cfg.fov_x_deg} the border rays graze the curved tissue; "
                    "use a smaller field of view"
                )
            t = (-b - np.sqrt(disc)) / (2 * a2)
            P = o[..., :2] + t[..., None] * d[..., :2]
            reach = np.maximum(reach, np.abs(P).reshape(-1, 2).max(0))
        hx, hy = reach + PATCH_MARGIN
        return (-float(hx), float(hx), -float(hy), float(hy))

    @staticmethod
    def _grid_triangles(nv: int, nu: int) -> np.ndarray:
        i, j = np.meshgrid(np.arange(nv - 1), np.arange(nu - 1), indexing="ij")
        a = (i * nu + j).ravel()
        b, c, d = a + 1, a + nu + 1, a + nu
        # Cell (i, j): triangle 2k = (a, b, c) where alpha >= beta, 2k + 1 = (a, c, d) below.
        return np.stack([np.stack([a, b, c], 1), np.stack([a, c, d], 1)], 1).reshape(-1, 3).astype(np.int64)

    def barycentric(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Triangle and barycentric weights of material points on the mesh.

        Args:
            uv: (N, 2) float64 material coordinates, m, inside the patch.

        Returns:
            (tri (N,) int64 triangle index, w (N, 3) float64 weights of its vertices).
        """
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        u0, _, v0, _ = self.patch
        nu, nv = len(self.grid_u), len(self.grid_v)
        fu = (uv[:, 0] - u0) / GRID_SPACING
        fv = (uv[:, 1] - v0) / GRID_SPACING
        if np.any((fu < 0) | (fu > nu - 1) | (fv < 0) | (fv > nv - 1)):
            raise InputError("barycentric: material points outside the tissue patch")
        j = np.minimum(np.floor(fu).astype(np.int64), nu - 2)
        i = np.minimum(np.floor(fv).astype(np.int64), nv - 2)
        al, be = fu - j, fv - i
        upper = al >= be
        tri = 2 * (i * (nu - 1) + j) + (~upper)
        w = np.where(upper[:, None], np.stack([1 - al, al - be, be], 1), np.stack([1 - be, al, be - al], 1))
        return tri, w

    def _track_grid(self) -> np.ndarray:
        """Material points of the GT tracks: a grid over the frame-0 view, ``track_step_px`` apart."""
        step = self.cfg.track_step_px * self.footprint
        T0 = self._T_w_c[0]
        # Where the frame-0 left rays meet the rest plane z = distance (enough to place a grid).
        d = self.rays_left[:: max(1, self.height // 16), :: max(1, self.width // 16)].reshape(-1, 3) @ T0[:3, :3].T
        o = T0[:3, 3]
        s = (self.cfg.distance - o[2]) / d[:, 2]
        P = o + s[:, None] * d
        lo, hi = P[:, :2].min(0), P[:, :2].max(0)
        us = np.arange(lo[0] + step / 2, hi[0] - step / 4, step)
        vs = np.arange(lo[1] + step / 2, hi[1] - step / 4, step)
        uu, vv = np.meshgrid(us, vs)
        return np.stack([uu, vv], -1).reshape(-1, 2)

    # ------------------------------------------------------------------ per-frame state
    def poses_left(self) -> np.ndarray:
        """(T, 4, 4) float64 ``T_w_c`` of the left camera (read-only)."""
        return self._T_w_c

    def pose_left(self, t: int) -> np.ndarray:
        """(4, 4) float64 ``T_w_c`` of the left camera at frame ``t``."""
        return self._T_w_c[self._check_t(t)].copy()

    def pose_right(self, t: int) -> np.ndarray:
        """(4, 4) float64 ``T_w_cr`` of the right camera: ``T_w_c @ inv(T_right_left)``."""
        return self.pose_left(t) @ np.linalg.inv(self.rig.T_right_left)

    def camera_moving(self) -> np.ndarray:
        """(T,) bool: frame t moves iff its pose differs from frame t-1 (frame 0: False)."""
        return mo.camera_moving_flags(self._T_w_c)

    def _check_t(self, t: int) -> int:
        if not 0 <= int(t) < self.frames:
            raise InputError(f"frame index {t} outside 0..{self.frames - 1}")
        return int(t)

    def displacement(self, uv: np.ndarray, t: int) -> np.ndarray:
        """Deformation ``d(uv, t)`` of material points from their rest position (analytic), m.

        Args:
            uv: (N, 2) float64 material coordinates.

        Returns:
            (N, 3) float64; exactly zero for ``deform = none``.
        """
        cfg = self.cfg
        uv = np.asarray(uv, np.float64).reshape(-1, 2)
        if cfg.deform == "none":
            return np.zeros((len(uv), 3))
        if uv is self.vertex_uv:  # the per-frame call: rest frames are cached
            n0, t0 = self._normal0, self._tangent0
        else:
            _, n0, t0 = self._rest_surface(uv)
        time_step = float(t) * self.stride  # the frame's time in the un-strided sequence
        if cfg.deform == "heartbeat":
            return mo.heartbeat_displacement(uv, n0, t0, time_step, cfg.heartbeat_amplitude, cfg.heartbeat_period,
                                             cfg.heartbeat_radius)
        d = mo.breathing_displacement(uv, n0, t0, time_step, cfg.breathing_amplitude, cfg.breathing_period,
                                      self._breath_phase)
        if cfg.deform == "tool":
            depth = mo.dent_depth_at(time_step, cfg.dent_depth, cfg.dent_period)
            d = d + mo.dent_displacement(uv, n0, DENT_CENTER_UV, cfg.dent_radius, depth)
        return d

    def vertices(self, t: int) -> np.ndarray:
        """(V, 3) float64 deformed mesh vertices at frame ``t`` (world, m)."""
        t = self._check_t(t)
        if self.cfg.deform == "none":
            return self.rest_vertices.copy()
        return self.rest_vertices + self.displacement(self.vertex_uv, t)

    def material_to_world(self, uv: np.ndarray, t: int, vertices: np.ndarray | None = None) -> np.ndarray:
        """World positions of material points at frame ``t`` (on the rendered mesh).

        Args:
            uv: (N, 2) float64 material coordinates, m.
            vertices: the frame's vertices when already computed.

        Returns:
            (N, 3) float64.
        """
        V = self.vertices(t) if vertices is None else vertices
        tri, w = self.barycentric(uv)
        return np.einsum("nk,nkd->nd", w, V[self.triangles[tri]])

    def tool_tip(self, t: int, vertices: np.ndarray | None = None) -> np.ndarray | None:
        """(3,) world position of the tool tip (the dent centre), or None without a tool."""
        if self.cfg.deform != "tool":
            return None
        return self.material_to_world(DENT_CENTER_UV[None], t, vertices)[0]

    def tool_vertices(self, t: int, vertices: np.ndarray | None = None) -> np.ndarray | None:
        """(M, 3) float64 world vertices of the tool cylinder at frame ``t``, or None."""
        tip = self.tool_tip(t, vertices)
        if tip is None:
            return None
        return self._tool_vertices @ self._R_w_tool.T + tip

    # ------------------------------------------------------------------ projection
    def project(self, P_w: np.ndarray, t: int, view: str = "left") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project world points into a camera of frame ``t`` (lens model included).

        Args:
            P_w: (N, 3) float64 world points, m.
            view: ``left`` or ``right``.

        Returns:
            (uv (N, 2) float64 pixels, z (N,) float64 depth in that camera,
            in_image (N,) bool: z > 0, inside the image's pixel-centre
            rectangle [0, W-1] x [0, H-1], and within the lens model's valid field).
        """
        if view not in ("left", "right"):
            raise InputError(f"project: view must be 'left' or 'right', got {view!r}")
        P_w = np.asarray(P_w, np.float64).reshape(-1, 3)
        T_w_c = self.pose_left(t) if view == "left" else self.pose_right(t)
        K, dist, rays = (
            (self.rig.K_left, self.rig.dist_left, self.rays_left)
            if view == "left"
            else (self.rig.K_right, self.rig.dist_right, self.rays_right)
        )
        P_c = (P_w - T_w_c[:3, 3]) @ T_w_c[:3, :3]
        z = P_c[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = P_c[:, :2] / z[:, None]
        # The lens polynomial folds back far outside the image: only trust it inside the rays' field.
        field = 1.05 * np.max(np.abs(rays[..., :2]).reshape(-1, 2), axis=0)
        ok = (z > 0) & np.all(np.abs(xy) <= field, axis=1)
        xy_d = distort_normalized(np.where(ok[:, None], xy, 0.0), dist) if np.any(dist != 0) else xy
        uv = np.stack([K[0, 0] * xy_d[:, 0] + K[0, 2], K[1, 1] * xy_d[:, 1] + K[1, 2]], 1)
        inside = ok & (uv[:, 0] >= 0) & (uv[:, 0] <= self.width - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= self.height - 1)
        uv = np.where(ok[:, None], uv, np.nan)
        return uv, np.where(ok, z, np.nan), inside

    # ------------------------------------------------------------------ rendering
    def _raycaster(self, V: np.ndarray, tool_V: np.ndarray | None) -> o3d.t.geometry.RaycastingScene:
        rc = o3d.t.geometry.RaycastingScene()
        gid = rc.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(self.triangles.astype(np.uint32)))
        if gid != TISSUE_ID:
            raise RuntimeError(f"unexpected tissue geometry id {gid}")
        if tool_V is not None:
            gid = rc.add_triangles(o3d.core.Tensor(tool_V.astype(np.float32)), o3d.core.Tensor(self._tool_triangles))
            if gid != TOOL_ID:
                raise RuntimeError(f"unexpected tool geometry id {gid}")
        return rc

    def _vertex_normals(self, V: np.ndarray) -> np.ndarray:
        nv, nu = len(self.grid_v), len(self.grid_u)
        G = V.reshape(nv, nu, 3)
        d_v, d_u = np.gradient(G, axis=(0, 1))
        n = np.cross(d_v, d_u)  # towards the camera for the rest surface
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        return n.reshape(-1, 3)

    def _shade_view(
        self, rc, rays_c: np.ndarray, T_w_c: np.ndarray, normals: np.ndarray, tool_tip: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        H, W = self.height, self.width
        rays = np.empty((H * W, 6), np.float32)
        rays[:, :3] = T_w_c[:3, 3]
        np.matmul(rays_c.reshape(-1, 3), T_w_c[:3, :3].T.astype(np.float32), out=rays[:, 3:])
        o_w, d_w = rays[:, :3], rays[:, 3:]
        ans = rc.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t_hit = ans["t_hit"].numpy()
        gid = ans["geometry_ids"].numpy()
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        bary = ans["primitive_uvs"].numpy().astype(np.float64)
        hit = np.isfinite(t_hit)
        tissue = hit & (gid == TISSUE_ID)
        tool = hit & (gid == TOOL_ID)
        depth = np.where(hit, t_hit, 0.0).astype(np.float32)  # rays have z = 1 in the camera: t = z
        rgb = np.zeros((H * W, 3), np.float32)
        uv = np.full((H * W, 2), np.nan)
        if np.any(tissue):
            f = prim[tissue]
            b = bary[tissue]
            w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], 1)
            uv_t = np.einsum("nk,nkd->nd", w, self._tri_uv[f])
            uv[tissue] = uv_t
            u0, _, v0, _ = self.patch
            albedo = sample_texture(
                self.texture,
                ((uv_t[:, 0] - u0) / self.texel).astype(np.float32),
                ((uv_t[:, 1] - v0) / self.texel).astype(np.float32),
            )
            n = np.einsum("nk,nkd->nd", w, normals[self.triangles[f]])
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            k = self.cfg.shading
            shade = (1.0 - k) + k * np.clip(n @ LIGHT_DIR_W, 0.0, 1.0)
            rgb[tissue] = albedo * shade[:, None].astype(np.float32)
        if np.any(tool) and tool_tip is not None:
            P = o_w[tool].astype(np.float64) + t_hit[tool, None].astype(np.float64) * d_w[tool]
            a = self._R_w_tool[:, 2]
            rel = P - tool_tip
            along = rel @ a
            radial = rel - along[:, None] * a
            rn = np.linalg.norm(radial, axis=1)
            n = np.where((rn > 0.98 * TOOL_RADIUS)[:, None], radial / np.maximum(rn, 1e-12)[:, None], -a)
            shade = (1.0 - TOOL_SHADING) + TOOL_SHADING * np.clip(n @ LIGHT_DIR_W, 0.0, 1.0)
            jaw = np.clip((TOOL_TIP_LENGTH - along) / 0.001, 0.0, 1.0)[:, None]  # 1 mm soft edge
            colour = TOOL_RGB * (1 - jaw) + TOOL_TIP_RGB * jaw
            rgb[tool] = (colour * shade[:, None]).astype(np.float32)
        return rgb.reshape(H, W, 3), depth.reshape(H, W), tissue.reshape(H, W), uv.reshape(H, W, 2)

    def render(self, t: int, tracks: bool = False) -> StereoFrame:
        """Render frame ``t`` in both views (noise-free).

        Args:
            t: frame index.
            tracks: also compute the frame's GT tracks (same ray-casting scene).

        Returns:
            a :class:`StereoFrame`.
        """
        t = self._check_t(t)
        V = self.vertices(t)
        tool_V = self.tool_vertices(t, V)
        tip = self.tool_tip(t, V)
        rc = self._raycaster(V, tool_V)
        normals = self._vertex_normals(V)
        T_l, T_r = self.pose_left(t), self.pose_right(t)
        left, dl, ml, uvl = self._shade_view(rc, self.rays_left, T_l, normals, tip)
        right, dr, mr, _ = self._shade_view(rc, self.rays_right, T_r, normals, tip)
        tr = self._tracks_with(rc, t, V) if tracks else None
        return StereoFrame(t, left, right, dl, dr, ml, mr, T_l, T_r, uvl, tr)

    # ------------------------------------------------------------------ ground-truth tracks
    def _tracks_with(self, rc, t: int, V: np.ndarray) -> dict[str, np.ndarray]:
        P_w = self.material_to_world(self.track_uv, t, V)
        uv, z, inside = self.project(P_w, t, "left")
        T_w_c = self.pose_left(t)
        o = T_w_c[:3, 3]
        d = P_w - o  # the point itself is at ray parameter 1
        ans = rc.cast_rays(o3d.core.Tensor(np.concatenate([np.broadcast_to(o, d.shape), d], 1).astype(np.float32)))
        t_hit = ans["t_hit"].numpy().astype(np.float64)
        first = (ans["geometry_ids"].numpy() == TISSUE_ID) & (np.abs(t_hit - 1.0) < VISIBILITY_TOL)
        P_c = (P_w - o) @ T_w_c[:3, :3]
        return {
            "points": np.where(np.isfinite(uv), uv, -1.0).astype(np.float32),
            "visible": inside & first,
            "points_3d": P_w,
            "points_cam": P_c,
        }

    def track_frame(self, t: int) -> dict[str, np.ndarray]:
        """GT tracks of the material grid ``track_uv`` at frame ``t`` in the left view.

        Returns:
            ``points`` (N, 2) float32 pixels (-1 where behind the camera or off
            the lens field), ``visible`` (N,) bool (inside the image, first hit
            of its ray: not under the tool, not self-occluded), ``points_3d``
            (N, 3) float64 world, ``points_cam`` (N, 3) float64 left camera.
        """
        t = self._check_t(t)
        V = self.vertices(t)
        return self._tracks_with(self._raycaster(V, self.tool_vertices(t, V)), t, V)


def _rotation_z_to(direction: np.ndarray) -> np.ndarray:
    """A rotation taking +z to the unit ``direction``."""
    z = np.asarray(direction, np.float64) / np.linalg.norm(direction)
    helper = np.array([0.0, 1.0, 0.0]) if abs(z[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], 1)
