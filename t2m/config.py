"""Typed configuration: dataclasses with a comment on every field, YAML in and out.

A run's configuration is :class:`Config`, built from defaults, then an optional
YAML file (``--config FILE``), then ``--set section.key=value`` overrides, and
saved beside the outputs so a run can be repeated from its folder. Unknown
sections or keys and values of the wrong type are :class:`ConfigError` s that
name the file or the override.

Later stages add their own section dataclass here and a field on ``Config``.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from t2m.errors import ConfigError
from t2m.options import (
    AlignRefine,
    DeformInit,
    DepthMode,
    Device,
    GateWeighting,
    LRCheck,
    RansacSampler,
    RobustKernel,
    SynthDeform,
    SynthMotion,
    choices,
)

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "default.yaml"

# The allowed values of the option fields, from their Literal types (t2m/options.py).
DEFORM_MODES = choices(SynthDeform)
MOTION_MODES = choices(SynthMotion)


@dataclass
class SynthConfig:
    """Analytic synthetic scene (``t2m synth``); lengths in metres."""

    frames: int = 60  # number of stereo frames
    width: int = 320  # image width, px
    height: int = 256  # image height, px
    fov_x_deg: float = 70.0  # horizontal field of view of the left camera, degrees
    baseline: float = 0.005  # stereo baseline, m (StereoMIS-like ~5 mm)
    distance: float = 0.06  # camera-to-tissue distance at rest, m
    deform: SynthDeform = "tool"  # tissue deformation
    motion: SynthMotion = "intermittent"  # camera motion (intermittent: static and moving segments)
    breathing_amplitude: float = 0.002  # peak breathing displacement, m
    breathing_period: float = 100.0  # breathing period, frames (4 s at 25 fps: 15 breaths per minute)
    dent_depth: float = 0.004  # maximum depth of the tool dent, m
    dent_radius: float = 0.008  # Gaussian radius of the dent, m
    dent_period: float = 30.0  # period of the dent depth oscillation (0.2..1 x dent_depth), frames
    relief: float = 0.003  # amplitude of the smooth bumps of the rest surface, m
    shading: float = 0.25  # strength of the world-fixed diffuse term (0 = albedo only)
    texture_wavelength_px: float = 6.0  # shortest texture wavelength at rest distance, px (>= 3: no aliasing)
    track_step_px: float = 16.0  # spacing of the GT track grid at rest distance, px
    fps: float = 25.0  # frame rate written into the .mp4
    segment_frames: int = 10  # frames per static / moving segment (intermittent)
    speed: float = 0.0006  # camera speed while moving, m per frame
    noise_sigma: float = 2.0 / 255.0  # image noise std on written frames (0 = none)
    seed: int = 0  # seed of the texture, the trajectory and the noise
    distort: bool = False  # lens distortion + small inter-camera rotation (unrectified rig)
    pngs: bool = False  # write video_frames/*.png instead of an .mp4


@dataclass
class LoggingConfig:
    """Console output."""

    level: str = "INFO"  # DEBUG | INFO | WARNING | ERROR
    progress: bool = True  # tqdm progress bars (off anyway when not a terminal)


@dataclass
class TrackingConfig:
    """Sliding-window Lucas–Kanade point tracker (``t2m/frontend/tracking.py``)."""

    window: int = 8  # frames in the sliding window of tracks (the paper's CoTracker3 online setting)
    cell_px: int = 16  # seeding grid cell, px: cells without a live track get a new point
    grid_queries: bool = True  # seed a cell's centre when it has no Shi-Tomasi corner
    corner_quality: float = 0.01  # a corner needs min-eigenvalue >= this x the frame's strongest
    corner_block: int = 3  # block size of the structure tensor for corners, px
    win_size: int = 21  # LK window, px (odd)
    pyramid_levels: int = 3  # LK pyramid levels above the full image
    min_eig: float = 0.0001  # LK minimum eigenvalue threshold (OpenCV minEigThreshold)
    fb_max_px: float = 1.0  # forward-backward error above this kills a track, px
    fb_scale_px: float = 0.5  # confidence factor exp(-0.5 (e_fb / fb_scale_px)^2)
    photo_max: float = 0.1  # LK mean |intensity residual| above this kills a track (grey 0..1)
    photo_scale: float = 0.05  # confidence factor exp(-e_photo / photo_scale)
    mask_dilate_px: int = 3  # the tool mask is grown by this many px before rejecting points
    border_px: int = 4  # points closer than this to the image edge are dropped, px


@dataclass
class GateConfig:
    """Motion gate, paper eq. 1 (``t2m/frontend/gate.py``)."""

    tau: float = 0.38  # g_t = [sigma_theta <= tau], rad (paper default)
    weighting: GateWeighting = "uniform"  # weights of the flow directions (uniform: eq. 1 as printed)
    min_flow_px: float = 0.1  # median flow below this: directions undefined, camera static (gate closed), px
    min_tracks: int = 10  # fewer correspondences than this: gate closed (pose held, warning)


@dataclass
class AlignConfig:
    """RANSAC + robust Umeyama alignment of lifted tracks, paper eq. 2 (``t2m/geometry/align.py``)."""

    threshold: float = 0.002  # inlier distance, m
    max_iterations: int = 1000  # cap on RANSAC hypotheses
    confidence_level: float = 0.999  # probability of drawing one all-inlier sample (adaptive count)
    kernel: RobustKernel = "huber"  # IRLS kernel on the inliers
    irls_iterations: int = 10  # IRLS rounds
    min_inliers: int = 12  # fewer inliers: degenerate (pose held)
    sampler: RansacSampler = "pycolmap"  # pycolmap (COLMAP LO-RANSAC, faster, same accuracy after IRLS) | ransac (t2m reference)
    min_depth: float = 0.005  # lifted points nearer than this are invalid, m
    max_depth: float = 0.5  # lifted points farther than this are invalid, m
    max_depth_jump: float = 0.05  # relative depth spread of the 2x2 neighbourhood above this: edge, invalid
    refine: AlignRefine = "reprojection"  # reprojection (LM on the inliers' 2D error after the 3D fit) | none


@dataclass
class PoseGraphConfig:
    """GTSAM iSAM2 pose graph (``t2m/frontend/posegraph.py``); sigmas in m and rad."""

    anchor_sigma: float = 1.0e-6  # prior on the first frame (m and rad)
    static_sigma: float = 1.0e-6  # zero-motion between-factor when g_t = 0 (m and rad)
    odometry_kernel: RobustKernel = "huber"  # m-estimator on whitened odometry residuals
    odometry_kernel_k: float = 1.345  # kernel threshold, whitened units
    min_sigma_trans: float = 1.0e-5  # floor on odometry translation sigmas, m
    min_sigma_rot: float = 1.0e-4  # floor on odometry rotation sigmas, rad
    prior_sigma_trans: float = 0.001  # pose-prior translation sigma, m
    prior_sigma_rot: float = 0.01  # pose-prior rotation sigma, rad
    prior_kernel: RobustKernel = "huber"  # m-estimator on whitened prior residuals
    prior_kernel_k: float = 1.345  # kernel threshold, whitened units
    relinearize_threshold: float = 0.001  # iSAM2 relinearisation threshold
    relinearize_skip: int = 1  # iSAM2: relinearise every this many updates


@dataclass
class OdometryConfig:
    """The online front end that chains tracker, gate, alignment and pose graph (``t2m odometry``)."""

    use_gate: bool = True  # False: the no-gating ablation (align on every frame with enough tracks)
    hold_sigma_trans: float = 0.01  # loose zero-motion factor when a frame is held (no depth/tracks), m
    hold_sigma_rot: float = 0.1  # the same, rad
    extra_iterations: int = 0  # extra iSAM2 iterations per frame
    seed: int = 0  # seed of the RANSAC sampling


@dataclass
class RectifyConfig:
    """Stereo rectification (``t2m rectify``, ``t2m/frontend/rectify.py``)."""

    alpha: float = 0.0  # cv2.stereoRectify free scaling: 0 = only valid pixels (zoomed), 1 = every source pixel kept

    def validate(self) -> "RectifyConfig":
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"rectify.alpha: expected 0..1, got {self.alpha}")
        return self


DEPTH_MODES = choices(DepthMode)
LR_CHECKS = choices(LRCheck)


@dataclass
class DepthConfig:
    """Stereo depth: SGBM + left-right check + WLS filter (``t2m depth``, ``t2m/frontend/depth.py``)."""

    min_depth: float = 0.03  # nearest depth searched and kept, m (sets the largest disparity)
    max_depth: float = 0.20  # farthest depth kept, m (sets the smallest disparity)
    block_size: int = 5  # SGBM matching block side, px (odd)
    p1: float = 8.0  # SGBM P1 per block pixel (P1 = p1 * block_size^2): penalty of +-1 px disparity steps
    p2: float = 32.0  # SGBM P2 per block pixel: penalty of larger jumps (> p1)
    uniqueness: int = 5  # SGBM uniqueness ratio, % (best cost must beat the second by this)
    speckle_window: int = 100  # largest disparity speckle removed, px (0 = off)
    speckle_range: int = 2  # disparity spread inside one speckle region, px
    pre_filter_cap: int = 63  # SGBM x-derivative clip (1..63)
    mode: DepthMode = "sgbm_3way"  # SGBM mode (sgbm_3way: fastest, parallel)
    lr_check: LRCheck = "right"  # left-right check: right (right-view matcher, ~2x the time) | internal (SGBM disp12MaxDiff) | off
    lr_max_diff: float = 1.0  # largest |d_left(x) - d_right(x - d)| kept, px (rounded up for internal)
    wls: bool = True  # ximgproc DisparityWLSFilter (edge-aware smoothing of the disparity)
    wls_lambda: float = 1000.0  # WLS smoothness weight (larger = smoother)
    wls_sigma: float = 1.0  # WLS colour sensitivity (smaller = stops at weaker edges)

    def validate(self) -> "DepthConfig":
        if not 0.0 < self.min_depth < self.max_depth:
            raise ConfigError(f"depth: need 0 < min_depth < max_depth, got {self.min_depth}, {self.max_depth}")
        if self.block_size < 1 or self.block_size % 2 == 0 or self.block_size > 25:
            raise ConfigError(f"depth.block_size: expected an odd number 1..25, got {self.block_size}")
        if not 0.0 <= self.p1 < self.p2:
            raise ConfigError(f"depth: need 0 <= p1 < p2, got p1={self.p1}, p2={self.p2}")
        if self.lr_check not in LR_CHECKS:
            raise ConfigError(f"depth.lr_check: expected one of {LR_CHECKS}, got {self.lr_check!r}")
        if self.mode not in DEPTH_MODES:
            raise ConfigError(f"depth.mode: expected one of {DEPTH_MODES}, got {self.mode!r}")
        if not 1 <= self.pre_filter_cap <= 63:
            raise ConfigError(f"depth.pre_filter_cap: expected 1..63, got {self.pre_filter_cap}")
        for name in ("uniqueness", "speckle_window", "speckle_range"):
            if getattr(self, name) < 0:
                raise ConfigError(f"depth.{name}: must be >= 0, got {getattr(self, name)}")
        if self.lr_max_diff < 0 or self.wls_lambda < 0 or self.wls_sigma <= 0:
            raise ConfigError("depth: lr_max_diff and wls_lambda must be >= 0 and wls_sigma > 0")
        return self


DEFORM_INITS = choices(DeformInit)


def _check_choice(where: str, value: Any, allowed: tuple[str, ...]) -> None:
    """ConfigError naming ``where`` unless ``value`` is one of ``allowed``."""
    if value not in allowed:
        raise ConfigError(f"{where}: expected one of {allowed}, got {value!r}")


@dataclass
class MappingConfig:
    """Online deformable Gaussian mapper, paper §2.2–2.3 (``t2m map``, ``t2m/mapping/mapper.py``).

    Loss weights are per metre (depth, rigidity, isometry) or per pixel (L_trk);
    the predecessor's rigidity/isometry weights 4 and 10 were per 0.1 m.
    """

    iterations: int = 30  # Adam iterations per frame after the first (scene, deformation, and delta-xi when g_t = 1)
    iterations_first: int = 200  # Adam iterations on the first frame (scene only)
    pose_iterations: int = 10  # pose-only iterations before adding Gaussians when delta-xi is optimised
    pose_alpha: float = 0.95  # pose-only iterations: only pixels whose rendered alpha exceeds this enter the loss
    seed_stride: int = 3  # first frame: one Gaussian per seed_stride-th pixel per axis on tissue with depth
    add_stride: int = 3  # later frames: the same for Gaussians added where the render is transparent
    add_alpha: float = 0.9  # add Gaussians on tissue pixels whose rendered alpha is below this
    init_opacity: float = 0.8  # opacity of new Gaussians
    scale_factor: float = 0.8  # new Gaussian scale = this x sqrt(mean squared 3-NN distance, existing Gaussians included)
    prune_opacity: float = 0.005  # Gaussians below this opacity are removed after each frame
    max_gaussians: int = 20000  # upper bound on their number (the longest unseen are dropped first)
    anchor_subsample: int = 64  # one anchor per this many Gaussians (random, seeded)
    anchor_k: int = 4  # nearest anchors per Gaussian (N of paper eq. 5)
    anchor_alpha: float = 45.0  # alpha of eq. 5, 1/m (predecessor: 4.5 per 0.1 m)
    max_anchors: int = 4000  # no new anchors beyond this many
    deform_init: DeformInit = "tracks"  # tracks (paper eqs. 4-5: from lifted tracked correspondences) | zero
    track_k: int = 4  # tracked points attached to an anchor (nearest within track_radius)
    track_radius: float = 0.004  # largest anchor-to-track distance for an attachment, m (8 mm over-smooths the tool dent)
    track_max_disp: float = 0.01  # lifted track displacements above this are outliers, m
    w_color: float = 5.0  # L1 photometric weight (paper / predecessor)
    w_depth: float = 10.0  # L1 depth weight, per metre (paper / predecessor)
    w_rigid: float = 40.0  # local rigidity weight, per metre
    w_iso: float = 100.0  # isometry weight, per metre
    w_rot: float = 1.0  # rotation consistency weight
    w_trk: float = 0.45  # L_trk weight, per pixel (Track2Map code w_track_2d)
    w_pose_prior: float = 0.25  # w_reg on |delta-xi|^2, m^2 + rad^2 (paper)
    lr_means: float = 1.6e-5  # Adam lr of canonical centres, m (predecessor 1.6e-4 x 0.1 m)
    lr_translation: float = 5.0e-5  # Adam lr of anchor translations, m
    lr_dquat: float = 1.0e-3  # Adam lr of anchor quaternion offsets
    lr_f_dc: float = 2.5e-3  # Adam lr of SH DC colour (predecessor)
    lr_scales: float = 5.0e-3  # Adam lr of log scales (predecessor)
    lr_quats: float = 1.0e-3  # Adam lr of Gaussian rotations (predecessor)
    lr_opacity: float = 0.01  # Adam lr of opacity logits (predecessor: 0, fixed; >0 lets pruning work)
    # Adam moves ~lr per step whatever the gradient; the front end leaves 0.01-0.07 mm per frame, and 0.1 mm /
    # 1 mrad steps (the Track2Map code's 1e-4) cost 0.6-1.8 dB of PSNR and raised the ATE (issue 7, docs/mapper.md)
    lr_pose_trans: float = 2.5e-5  # Adam lr of the translation part rho of delta-xi, m
    lr_pose_rot: float = 2.5e-4  # Adam lr of the rotation part phi of delta-xi, rad
    lr_pose_joint: float = 1.0  # the same rates times this in the joint (scene + pose) iterations; 0 = pose fixed there
    freeze_visits: float = 100.0  # gradient weight 1 - sigmoid(freeze_slope (visits - freeze_visits)) (predecessor)
    freeze_slope: float = 0.1  # slope of that sigmoid, 1/iteration
    min_valid_pixels: int = 64  # fewer tissue pixels with valid depth: the frame adds and moves nothing
    no_pose_opt: bool = False  # ablation: never refine the pose (T_t = T_t^init)
    no_gating: bool = False  # ablation: refine the pose on every frame, whatever g_t
    no_deformation: bool = False  # ablation: rigid scene (no anchors, no deformation)
    seed: int = 0  # seed of the anchor sampling
    device: Device = "cpu"  # torch device of the mapper: cpu | cuda | auto (cuda when torch sees a GPU, else cpu)
    record_deformation: bool = True  # keep each mapped frame's anchor state (WS/deformation.npz; t2m render --frame)

    def validate(self) -> "MappingConfig":
        for name in ("iterations", "iterations_first", "pose_iterations", "min_valid_pixels"):
            if getattr(self, name) < 0:
                raise ConfigError(f"mapping.{name}: must be >= 0, got {getattr(self, name)}")
        for name in ("seed_stride", "add_stride", "anchor_subsample", "anchor_k", "track_k", "max_gaussians",
                     "max_anchors"):
            if getattr(self, name) < 1:
                raise ConfigError(f"mapping.{name}: must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.init_opacity < 1.0:
            raise ConfigError(f"mapping.init_opacity: expected 0..1 (exclusive), got {self.init_opacity}")
        if not 0.0 <= self.prune_opacity < 1.0 or not 0.0 < self.add_alpha <= 1.0:
            raise ConfigError("mapping: need 0 <= prune_opacity < 1 and 0 < add_alpha <= 1")
        _check_choice("mapping.deform_init", self.deform_init, DEFORM_INITS)
        _check_choice("mapping.device", self.device, choices(Device))
        if not 0.0 <= self.pose_alpha < 1.0:
            raise ConfigError(f"mapping.pose_alpha: must be in [0, 1), got {self.pose_alpha}")
        for name in ("scale_factor", "track_radius", "track_max_disp"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"mapping.{name}: must be positive, got {getattr(self, name)}")
        for name in ("anchor_alpha", "w_color", "w_depth", "w_rigid", "w_iso", "w_rot", "w_trk", "w_pose_prior",
                     "lr_means", "lr_translation", "lr_dquat", "lr_f_dc", "lr_scales", "lr_quats", "lr_opacity",
                     "lr_pose_trans", "lr_pose_rot", "lr_pose_joint", "freeze_slope"):
            if not getattr(self, name) >= 0:
                raise ConfigError(f"mapping.{name}: must be >= 0, got {getattr(self, name)}")
        return self


@dataclass
class RunConfig:
    """The online loop of ``t2m run`` (front end, mapper, outputs, checkpoints)."""

    keyframe_every: int = 1  # process every k-th frame of the range (1 = all)
    keyframe_min_flow_px: float = 0.0  # > 0: map a frame only when tracks moved this far (median) since the last mapped one
    keyframe_max_gap: int = 10  # with keyframe_min_flow_px: map at least every this many processed frames
    checkpoint_every: int = 10  # write WS/checkpoint/ every this many processed frames (0 = never)
    refine_sigma_trans: float = 0.0002  # the mapper's refined pose enters the pose graph with this sigma, m
    refine_sigma_rot: float = 0.002  # the same, rad
    save_renders: bool = True  # write WS/renders/NNNNNN.png
    save_render_depth: bool = False  # also write the rendered depth, WS/renders/depth/NNNNNN.npy (float32 m)
    mesh_voxel: float = 0.001  # TSDF voxel of the exported mesh, m
    mesh_trunc: float = 0.004  # TSDF truncation distance, m


@dataclass
class Config:
    """Everything a t2m run reads; one section per stage."""

    synth: SynthConfig = field(default_factory=SynthConfig)
    logging: LoggingConfig = field(default_factory=LoggingConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)
    gate: GateConfig = field(default_factory=GateConfig)
    align: AlignConfig = field(default_factory=AlignConfig)
    posegraph: PoseGraphConfig = field(default_factory=PoseGraphConfig)
    rectify: RectifyConfig = field(default_factory=RectifyConfig)
    depth: DepthConfig = field(default_factory=DepthConfig)
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    run: RunConfig = field(default_factory=RunConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self) -> "Config":
        """Check values that a type alone cannot; raise ConfigError."""
        s = self.synth
        if s.deform not in DEFORM_MODES:
            raise ConfigError(f"synth.deform: expected one of {DEFORM_MODES}, got {s.deform!r}")
        if s.motion not in MOTION_MODES:
            raise ConfigError(f"synth.motion: expected one of {MOTION_MODES}, got {s.motion!r}")
        if s.frames < 1 or s.width < 16 or s.height < 16:
            raise ConfigError(
                f"synth: need frames >= 1 and a size of at least 16x16, got "
                f"{s.frames} frames of {s.width}x{s.height}"
            )
        if s.width % 2 or s.height % 2:
            raise ConfigError(f"synth: width and height must be even, got {s.width}x{s.height}")
        if s.baseline <= 0 or s.distance <= 0:
            raise ConfigError("synth: baseline and distance must be positive")
        if not 10.0 <= s.fov_x_deg <= 120.0:
            raise ConfigError(f"synth.fov_x_deg: expected 10..120 degrees, got {s.fov_x_deg}")
        for name in ("breathing_period", "dent_period", "dent_radius", "fps", "track_step_px"):
            if getattr(s, name) <= 0:
                raise ConfigError(f"synth.{name}: must be positive, got {getattr(s, name)}")
        for name in ("breathing_amplitude", "dent_depth", "relief", "speed", "noise_sigma"):
            if getattr(s, name) < 0:
                raise ConfigError(f"synth.{name}: must be >= 0, got {getattr(s, name)}")
        if s.segment_frames < 1:
            raise ConfigError(f"synth.segment_frames: must be >= 1, got {s.segment_frames}")
        if not 0.0 <= s.shading <= 1.0:
            raise ConfigError(f"synth.shading: expected 0..1, got {s.shading}")
        if s.texture_wavelength_px < 3.0:
            raise ConfigError(f"synth.texture_wavelength_px: must be >= 3 px (aliasing below), got {s.texture_wavelength_px}")
        self.rectify.validate()
        self.depth.validate()
        self.mapping.validate()
        if self.logging.level.upper() not in ("DEBUG", "INFO", "WARNING", "ERROR"):
            raise ConfigError(f"logging.level: unknown level {self.logging.level!r}")
        for where, value, option_type in (
            ("gate.weighting", self.gate.weighting, GateWeighting),
            ("align.kernel", self.align.kernel, RobustKernel),
            ("align.refine", self.align.refine, AlignRefine),
            ("align.sampler", self.align.sampler, RansacSampler),
            ("posegraph.odometry_kernel", self.posegraph.odometry_kernel, RobustKernel),
            ("posegraph.prior_kernel", self.posegraph.prior_kernel, RobustKernel),
        ):
            allowed = choices(option_type)
            if value not in allowed:
                raise ConfigError(f"{where}: expected one of {allowed}, got {value!r}")
        if self.tracking.window < 2 or self.tracking.win_size % 2 == 0:
            raise ConfigError("tracking: window must be >= 2 and win_size odd")
        if self.gate.tau <= 0 or self.align.threshold <= 0:
            raise ConfigError("gate.tau and align.threshold must be positive")
        return self


def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Convert a YAML/CLI value to a field type, or raise ConfigError naming ``where``.

    An option field (a ``Literal`` of strings) is read as a string here; ``validate``
    checks the value against its choices.
    """
    if typing.get_origin(typ) is typing.Literal:
        typ = str
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "1", "false", "no", "off", "0"):
            return value.lower() in ("true", "yes", "on", "1")
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if typ is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        try:
            if isinstance(value, float) and not value.is_integer():
                raise ValueError
            return int(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
    if typ is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if typ is str:
        if isinstance(value, (dict, list)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    return value


def _apply(section_obj: Any, updates: dict[str, Any], where: str) -> None:
    hints = typing.get_type_hints(type(section_obj))
    names = {f.name for f in dataclasses.fields(section_obj)}
    for key, value in updates.items():
        if key not in names:
            raise ConfigError(f"{where}: unknown key {key!r} (known: {', '.join(sorted(names))})")
        typ = hints[key]
        if dataclasses.is_dataclass(typ):
            if not isinstance(value, dict):
                raise ConfigError(f"{where}.{key}: expected a mapping")
            _apply(getattr(section_obj, key), value, f"{where}.{key}")
        else:
            setattr(section_obj, key, _coerce(value, typ, f"{where}.{key}"))


def update_from_dict(cfg: Config, data: dict[str, Any], where: str = "config") -> Config:
    """Apply a nested mapping of overrides to ``cfg`` in place and return it."""
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of sections")
    _apply(cfg, data, where)
    return cfg


def load_config(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Defaults, then ``configs/default.yaml`` (if shipped), then ``path``, then overrides.

    Args:
        path: a YAML file with a subset of the sections, or None.
        overrides: ``"section.key=value"`` strings (values parsed as YAML scalars).
    """
    cfg = Config()
    for p in [DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else None, path]:
        if p is None:
            continue
        p = Path(p)
        if not p.is_file():
            raise ConfigError(f"{p}: configuration file not found")
        try:
            data = yaml.safe_load(p.read_text()) or {}
        except yaml.YAMLError as exc:
            raise ConfigError(f"{p}: not valid YAML ({exc.__class__.__name__})") from None
        update_from_dict(cfg, data, where=str(p))
    for item in overrides:
        if "=" not in item or "." not in item.split("=", 1)[0]:
            raise ConfigError(f"--set {item!r}: expected section.key=value")
        dotted, raw = item.split("=", 1)
        try:
            value = yaml.safe_load(raw) if raw != "" else ""
        except yaml.YAMLError:
            value = raw
        nested: dict[str, Any] = {}
        cur = nested
        parts = dotted.split(".")
        for part in parts[:-1]:
            cur = cur.setdefault(part, {})
        cur[parts[-1]] = value
        update_from_dict(cfg, nested, where=f"--set {dotted}")
    return cfg.validate()


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved configuration as YAML (atomically)."""
    from t2m.io.workspace import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(cfg.to_dict(), sort_keys=False))
