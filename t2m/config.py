"""Typed configuration: dataclasses with a comment on every field, YAML in and out.

A run's configuration is :class:`Config`, built from defaults, then an optional
YAML file (``--config FILE``), then ``--set section.key=value`` overrides, and
saved beside the outputs so a run can be repeated from its folder. Unknown
sections or keys and values of the wrong type are :class:`ConfigError` s that
name the file or the override.

Later stages add their own section dataclass here and a field on ``Config``.
"""

from __future__ import annotations

import copy
import dataclasses
import fnmatch
import functools
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from t2m.errors import ConfigError
from t2m.options import (
    AlignRefine,
    AsyncFull,
    DeformInit,
    DepthKind,
    DepthMode,
    Device,
    FreezeOn,
    FreezeParams,
    GateMode,
    GateWeighting,
    LRCheck,
    MappingMode,
    MappingScaling,
    MaskPolarity,
    RansacSampler,
    RobustKernel,
    SynthDeform,
    SynthMotion,
    choices,
)

#: A scale-dependent field's value that is derived per sequence from the calibration and the first frame's
#: disparities (:func:`t2m.geometry.scale.resolve_scale`, docs/scale.md) instead of written in the config.
AUTO = "auto"
#: The annotation of such a field: a number, or :data:`AUTO`.
AutoFloat = typing.Union[float, typing.Literal["auto"]]

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "default.yaml"

# The allowed values of the option fields, from their Literal types (t2m/options.py).
DEFORM_MODES = choices(SynthDeform)
MOTION_MODES = choices(SynthMotion)
GATE_MODES = choices(GateMode)


@dataclass
class SynthConfig:
    """Analytic synthetic scene (``t2m synth``); lengths in metres."""

    frames: int = 60  # number of stereo frames
    stride: int = 1  # keep every stride-th frame of a stride-times longer sequence (fast motion between frames)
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
    heartbeat_amplitude: float = 0.003  # heartbeat: peak slide of the beating patch along the surface, m
    heartbeat_period: float = 14.0  # heartbeat: frames per beat (out and back)
    heartbeat_radius: float = 0.03  # heartbeat: radius of the patch's rigid core, m (an 8 mm rim fades out)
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
    mono: bool = False  # also write a monocular copy with "learned" depth maps under OUT/mono/ (docs/monocular.md)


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
    # LK runs on the grey image with its local mean and contrast removed, over a Gaussian of this sigma as a
    # fraction of the image width (0 = raw grey): real footage changes exposure between frames, which LK's
    # brightness constancy does not survive (hamlyn6, docs/frontend-motion.md)
    normalize_sigma: float = 0.2


@dataclass
class GateConfig:
    """Motion gate (``t2m/frontend/gate.py``): rigid-fit test (default) or paper eq. 1."""

    mode: GateMode = "rigid"  # rigid: flow of a robust rigid fit to the lifted tracks | sigma_theta: eq. 1
    open_angle: float = 0.002  # rigid: open when the fitted motion's flow exceeds this angle, rad (flow px / f)
    hysteresis: float = 0.15  # rigid: the frame after one opened on open_angle needs hysteresis * open_angle (1 = off)
    significance: float = 22.46  # rigid: chi-square (6 dof) of the fitted motion against identity to open (p = 1e-3)
    tau: float = 0.38  # sigma_theta: g_t = [sigma_theta <= tau], rad (paper default)
    weighting: GateWeighting = "uniform"  # weights of the flow directions (uniform: eq. 1 as printed)
    min_flow_px: float = 0.1  # median flow below this: directions undefined, camera static (gate closed), px
    min_tracks: int = 10  # fewer correspondences than this: gate closed (pose held, warning)
    # camera motion accumulates, tissue motion returns (TissueReturn): an excursion from the rest frame whose
    # displacement comes back below return_fraction of its peak within return_window frames is tissue motion
    return_window: int = 60  # frames (0 = off)
    return_fraction: float = 0.35
    envelope_margin: float = 1.5  # later excursions below this x the largest returned one stay closed
    return_min_tracks: int = 20  # tracks alive since the rest frame needed to measure the return
    return_min_nonrigid: float = 0.1  # a returned excursion is tissue only if its residual / rigid flow is this high
    return_max_loop: float = 0.2  # ... and its path encloses at most this x peak^2 (a camera circling back: loops)


@dataclass
class AlignConfig:
    """RANSAC + robust Umeyama alignment of lifted tracks, paper eq. 2 (``t2m/geometry/align.py``)."""

    threshold: AutoFloat = AUTO  # inlier distance, m (auto: 0.7 px of disparity at the first frame's median depth)
    max_iterations: int = 1000  # cap on RANSAC hypotheses
    confidence_level: float = 0.999  # probability of drawing one all-inlier sample (adaptive count)
    kernel: RobustKernel = "huber"  # IRLS kernel on the inliers
    irls_iterations: int = 10  # IRLS rounds
    min_inliers: int = 12  # fewer inliers: degenerate (pose held)
    # pycolmap (COLMAP LO-RANSAC, faster, same accuracy after IRLS) | ransac (t2m reference)
    sampler: RansacSampler = "pycolmap"
    min_depth: AutoFloat = AUTO  # lifted points nearer than this are invalid, m (auto: depth.min_depth)
    max_depth: AutoFloat = AUTO  # lifted points farther than this are invalid, m (auto: depth.max_depth)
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
    relocalise: bool = True  # tracks lost or alignment failed: SIFT matches against recent frames (relocalise.py)
    relocalise_keep: int = 4  # recent frames with a measured pose kept to relocalise against


@dataclass
class RectifyConfig:
    """Stereo rectification (``t2m rectify``, ``t2m/frontend/rectify.py``)."""

    alpha: float = 0.0  # cv2.stereoRectify free scaling: 0 = only valid pixels (zoomed), 1 = every source pixel kept
    # detect black / constant image borders and the scope's circular vignette once per sequence
    # (t2m/frontend/borders.py) and mask them like the tool: no depth, no tracks, no loss there
    auto_mask: bool = True
    auto_mask_frames: int = 8  # the first this many frames the border detection looks at
    # what a nonzero pixel of the sequence's masks/ marks: tissue (t2m, StereoMIS), tool (EndoNeRF), or auto
    # (the layout's own: tool in an EndoNeRF folder, else tissue) (--mask-polarity)
    mask_polarity: MaskPolarity = "auto"

    def validate(self) -> "RectifyConfig":
        return validate_section(self)


DEPTH_MODES = choices(DepthMode)
LR_CHECKS = choices(LRCheck)


@dataclass
class DepthConfig:
    """Stereo depth: SGBM + left-right check + WLS filter (``t2m depth``, ``t2m/frontend/depth.py``)."""

    # nearest depth searched and kept, m (sets the largest disparity; auto: disparity width / 6)
    min_depth: AutoFloat = AUTO
    # farthest depth kept, m (sets the smallest disparity; auto: a third of the first frame's smallest disparity)
    max_depth: AutoFloat = AUTO
    block_size: int = 5  # SGBM matching block side, px (odd)
    p1: float = 8.0  # SGBM P1 per block pixel (P1 = p1 * block_size^2): penalty of +-1 px disparity steps
    p2: float = 32.0  # SGBM P2 per block pixel: penalty of larger jumps (> p1)
    uniqueness: int = 5  # SGBM uniqueness ratio, % (best cost must beat the second by this)
    speckle_window: int = 100  # largest disparity speckle removed, px (0 = off)
    speckle_range: int = 2  # disparity spread inside one speckle region, px
    pre_filter_cap: int = 63  # SGBM x-derivative clip (1..63)
    mode: DepthMode = "sgbm_3way"  # SGBM mode (sgbm_3way: fastest, parallel)
    # left-right check: right (right-view matcher, ~2x the time) | internal (SGBM disp12MaxDiff) | off
    lr_check: LRCheck = "right"
    lr_max_diff: float = 1.0  # largest |d_left(x) - d_right(x - d)| kept, px (rounded up for internal)
    wls: bool = True  # ximgproc DisparityWLSFilter (edge-aware smoothing of the disparity)
    wls_lambda: float = 1000.0  # WLS smoothness weight (larger = smoother)
    wls_sigma: float = 1.0  # WLS colour sensitivity (smaller = stops at weaker edges)
    pair_check: bool = True  # per frame: identical (zero disparity) or swapped views -> warning, no depth

    def validate(self) -> "DepthConfig":
        return validate_section(self)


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

    iterations: int = 100  # Adam iterations per frame after the first (scene, deformation, and delta-xi when g_t = 1)
    iterations_first: int = 200  # Adam iterations on the first frame (scene only)
    # pose-only iterations before growth and the joint ones when delta-xi is optimised (MonoGS-style tracking);
    # 0: the pose is optimised in the joint iterations only (10 until issue 11: their PSNR stayed flat or fell)
    pose_iterations: int = 0
    pose_alpha: float = 0.95  # pose-only iterations: only pixels whose rendered alpha exceeds this enter the loss
    seed_stride: int = 3  # first frame: one Gaussian per seed_stride-th pixel per axis on tissue with depth
    add_stride: int = 3  # later frames: the same for Gaussians added where the render is transparent
    add_alpha: float = 0.9  # add Gaussians on tissue pixels whose rendered alpha is below this
    # new Gaussians on partly covered pixels get the opacity that lifts the pixel to add_alpha (at least 0.05 x
    # init_opacity, at most init_opacity), so they fill the missing coverage; false: init_opacity everywhere
    # (before issue 11: opaque blobs on the map's 0.5-0.9 alpha speckle, -1 dB at once on the demo)
    add_fill: bool = True
    # > 0: also add Gaussians where the render's colour is off by more than this (mean |error| over channels,
    # 0..1): detail the map lacks where it is opaque (the camera came closer, the view changed)
    add_error: float = 0.1
    seed_fill_px: int = 8  # > 0: seed / grow tissue pixels without depth at the nearest valid depth within this, px
    # > 0: Gaussians on the observed surface larger than this x a new Gaussian's size (scale_factor x add_stride
    # px) in the current view are replaced by finer ones (the camera came closer than the map was seeded from)
    refine_coarse: float = 2.0
    init_opacity: float = 0.8  # opacity of new Gaussians
    # new Gaussian scale = this x sqrt(mean squared 3-NN distance, existing Gaussians included)
    scale_factor: float = 0.8
    prune_opacity: float = 0.005  # Gaussians below this opacity are removed after each frame
    # upper bound on their number at 320x256 (the longest unseen are dropped first); run.mapping_scaling grows it
    # with the image: 40000 -> 77500 at 640x480 (20000 cracked 640x480 maps, 80000 held them: issue 17)
    max_gaussians: int = 40000
    anchor_subsample: int = 64  # one anchor per this many Gaussians (random, seeded)
    anchor_k: int = 4  # nearest anchors per Gaussian (N of paper eq. 5)
    anchor_alpha: float = 45.0  # alpha of eq. 5, 1/m (predecessor: 4.5 per 0.1 m)
    max_anchors: int = 4000  # no new anchors beyond this many
    deform_init: DeformInit = "tracks"  # tracks (paper eqs. 4-5: from lifted tracked correspondences) | zero
    track_k: int = 4  # tracked points attached to an anchor (nearest within track_radius)
    # largest anchor-to-track distance for an attachment, m (8 mm over-smooths the tool dent)
    track_radius: float = 0.004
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
    # the scene's rates (means, quats, scales, opacity, colour) start a frame's mapping at b x the rate and
    # fall geometrically to 1 x at lr_boost_span x the frame's iteration cap; b = lr_boost on the first frame,
    # (photometric term at the start / the first frame's final one) ** lr_boost_power within [1, lr_boost] on
    # a later one (1 = constant rates)
    lr_boost: float = 16.0
    lr_boost_span: float = 1.5
    lr_boost_power: float = 2.0
    # visit weighting (the predecessor's "grad weighing"): w = 1 - sigmoid(freeze_slope (visits - freeze_visits)),
    # visits = the steps a Gaussian was visible in, w fixed at a frame's start. On the gradient (freeze_on
    # gradient, the predecessor's) Adam's normalised step cancels w: it is an on/off switch at
    # freeze_visits + 166 steps (float32: w = 0 there); on the update (freeze_on update) each step is scaled by w
    freeze_visits: float = 100.0
    freeze_slope: float = 0.1  # slope of that sigmoid, 1/iteration
    freeze_on: FreezeOn = "gradient"  # gradient (predecessor; an on/off switch under Adam) | update (a weight)
    freeze_params: FreezeParams = "all"  # all Gaussian parameters | means (the centres; the appearance stays free)
    min_valid_pixels: int = 64  # fewer tissue pixels with valid depth: the frame adds and moves nothing
    # per-frame convergence stop: a frame's mapping stops when its scene loss (the loss without the pose terms
    # L_trk and ||dxi||^2) fell by less than converge_rtol (relative) over the last converge_window iterations;
    # iterations stays the cap (0 = off: always the cap)
    converge_window: int = 10
    converge_rtol: float = 0.01
    # > 0: a later frame's mapping also stops, after converge_min iterations, once its photometric L1 on tissue
    # is at most this x the first frame's final one (what the map achieves after iterations_first: the
    # sequence's attainable fit; frames already that well explained need no more steps); 0 = off
    converge_floor: float = 1.25
    converge_min: int = 10
    # coarse to fine: a frame's first coarse_iterations (the first frame: coarse_iterations_first) run on the
    # image, depth and masks averaged 2x2 (a quarter of the pixels to composite); the convergence rules count
    # the full-resolution iterations after them only; 0 = every iteration at full resolution (and so for
    # images with a side shorter than coarse_min_side: on 320x256 the first frame's 150 coarse steps cost the
    # demo 0.38 dB for 1 s; on 640x480 / 640x512 they save 6 s, +0.5 dB on hamlyn6). A later frame
    # runs them only when its photometric L1 at the start is at least coarse_ratio x the first frame's final
    # one (a large change: real frames far apart); consecutive synthetic frames start at 1.1-1.6 x
    coarse_iterations: int = 10
    coarse_iterations_first: int = 150
    coarse_ratio: float = 2.0
    coarse_min_side: int = 400
    # per-frame affine exposure: the render times exp(gain) plus bias, per channel, optimised with the frame
    # (initialised from the previous frame's), w_exposure |(gain, bias)|^2; the first frame is the reference
    exposure: bool = False
    w_exposure: float = 1.0
    lr_exposure: float = 0.01
    # specular highlights (HSV value >= specular_value and saturation <= specular_saturation, grown 2 px) are
    # left out of the photometric and depth losses and of seeding (t2m.imageops.specular_mask); false = kept
    specular: bool = False
    specular_value: float = 0.9
    specular_saturation: float = 0.3
    no_pose_opt: bool = False  # ablation: never refine the pose (T_t = T_t^init)
    no_gating: bool = False  # ablation: refine the pose on every frame, whatever g_t
    no_deformation: bool = False  # ablation: rigid scene (no anchors, no deformation)
    seed: int = 0  # seed of the anchor sampling
    device: Device = "cpu"  # torch device of the mapper: cpu | cuda | auto (cuda when torch sees a GPU, else cpu)
    record_deformation: bool = True  # keep each mapped frame's anchor state (WS/deformation.npz; t2m render --frame)

    def validate(self) -> "MappingConfig":
        return validate_section(self)


@dataclass
class RunConfig:
    """The online loop of ``t2m run`` (front end, mapper, outputs, checkpoints)."""

    keyframe_every: int = 1  # process every k-th frame of the range (1 = all)
    # > 0: map a frame only when tracks moved this far (median) since the last mapped one
    keyframe_min_flow_px: float = 0.0
    keyframe_max_gap: int = 10  # with keyframe_min_flow_px: map at least every this many processed frames
    # > 0: every this-th processed frame (not the first) is held out of the mapping: rendered at the front end's
    # pose and scored (metrics.json psnr_holdout), not optimised on (the EndoNeRF test split: 8; --holdout)
    holdout_every: int = 0
    checkpoint_every: int = 10  # write WS/checkpoint/ every this many processed frames (0 = never)
    refine_sigma_trans: float = 0.0002  # the mapper's refined pose enters the pose graph with this sigma, m
    refine_sigma_rot: float = 0.002  # the same, rad
    # a lost frame: pose-only alignment of this many Adam steps against the map from the constant-velocity
    # prediction (0 = off), accepted when the map then explains the frame within map_tracking_margin dB of
    # the recent mapped frames' PSNR
    map_tracking_steps: int = 60
    map_tracking_margin: float = 3.0
    save_renders: bool = True  # write WS/renders/NNNNNN.png
    save_render_depth: bool = False  # also write the rendered depth, WS/renders/depth/NNNNNN.npy (float32 m)
    mesh_voxel: AutoFloat = AUTO  # TSDF voxel of the exported mesh, m (auto: the map's median depth / 60)
    mesh_trunc: AutoFloat = AUTO  # TSDF truncation distance, m (auto: 4 voxels)
    mesh_min_component: int = 100  # mesh.ply: connected components of fewer triangles are dropped (0 = keep all)
    sh_degree: int = 0  # gaussians.ply SH degree: 0 = f_dc only; 1..3 add zero f_rest_* (3: the 45 Inria loaders want)
    # sync: map every frame in the loop (deterministic; --resume) | async: a worker thread maps keyframes
    # while the front end runs ahead, refined poses join the pose graph when they arrive (t2m/pipeline_async.py)
    mapping_mode: MappingMode = "sync"
    async_queue: int = 1  # async: keyframes waiting for the mapper at most (the one being mapped not counted)
    # async, a keyframe due with the queue full: skip_static = render it only if the camera rested since the
    # last keyframe, else wait | skip = render it only | wait = the front end waits for the mapper
    async_full: AsyncFull = "skip_static"
    async_max_lag: int = 4  # async: frames the front end may run ahead of the mapper (then it waits)
    # auto: above 320x256 px, mapping.max_gaussians x r^budget_exponent and the seed/add strides x
    # r^((1 - budget_exponent) / 2), r = pixels / (320 x 256) (scale_mapping_to_size) | fixed: as given
    mapping_scaling: MappingScaling = "auto"
    budget_exponent: float = 0.5  # 0: the same number of Gaussians, coarser | 1: the same density (x pixels)


@dataclass
class MonocularConfig:
    """Monocular mode: the left view alone, depth maps from an external model (``--monocular``, docs/monocular.md)."""

    enabled: bool = False  # left view only; depth from depth_dir instead of stereo (t2m run / odometry --monocular)
    depth_dir: str = ""  # folder of one map per frame, NNNNNN.npy (float) or 16-bit NNNNNN.png (--depth-dir)
    # metric: metres | relative: an affine map of depth | inverse-relative: an affine map of 1/depth (--depth-kind)
    depth_kind: DepthKind = "metric"
    # first frame: metric depth = depth_scale x map (relative) or depth_scale / map (inverse-relative); metric maps:
    # a unit factor. 0 = choose it so that the first frame's median depth is first_median_depth (--depth-scale)
    depth_scale: float = 0.0
    png_scale: float = 0.001  # map value of one count of a 16-bit PNG map (0.001: millimetres -> metres)
    first_median_depth: float = 0.06  # depth_scale 0 (relative kinds): the first frame's median depth, m
    min_points: int = 20  # fewer tracks with an earlier 3D anchor: the frame keeps the previous frame's fit
    pnp_reproj_px: float = 2.0  # PnP RANSAC inlier bound on the anchors' reprojection error, px
    fit_threshold: float = 0.03  # RANSAC inlier bound on the relative depth residual |z_fit / z_anchor - 1|
    fit_iterations: int = 200  # RANSAC 2-point samples of the per-frame affine fit
    min_spread: float = 0.02  # relative spread (std / mean) of the map at the anchors below this: scale-only fit
    anchor_max_age: int = 8  # a track's 3D anchor is renewed after this many frames (follows slow deformation)
    seed: int = 0  # seed of the RANSAC sampling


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
    monocular: MonocularConfig = field(default_factory=MonocularConfig)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def validate(self, origins: dict[str, str] | None = None) -> "Config":
        """Check every field against :data:`LIMITS` and :data:`ORDERED`; raise ConfigError.

        Args:
            origins: ``"section.key"`` -> where the value came from (a file, ``--set ...``,
                an option such as ``--every``), named in the message; see :func:`load_config`.
        """
        for name in SECTIONS:
            validate_section(getattr(self, name), origins)
        for lo_key, hi_key in ORDERED:
            lo, hi = _get(self, lo_key), _get(self, hi_key)
            if AUTO in (lo, hi):  # resolved per sequence, checked there (t2m.geometry.scale)
                continue
            if not lo < hi:
                key = max((lo_key, hi_key), key=lambda k: _rank((origins or {}).get(k)))
                raise ConfigError(f"{_label(key, origins)}: need {lo_key} < {hi_key}, got {lo} and {hi}")
        return self


# --------------------------------------------------------------------------- validation, one table

INT32_MAX = 2**31 - 1  # every int field must fit the int32 that OpenCV / torch / GTSAM take
MAX_IMAGE_SIDE = 8192  # px; also the bound of ``--size`` (t2m/cli/common.py)
MIN_IMAGE_SIDE = 16  # px, the lower bound of ``--size``: below this no SGBM block, LK window or seeding cell fits
MAX_ITERATIONS = 100_000  # per-frame iteration counts above this would not finish


@dataclass(frozen=True)
class Limit:
    """The allowed values of one numeric field: ``lo..hi`` (each end in or out), optionally odd or even.

    Every float must also be finite and every int fit in int32, whatever the limit.
    """

    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False  # True: lo itself is refused
    hi_open: bool = False  # True: hi itself is refused
    parity: str = ""  # "odd" | "even" | "" (ints only)

    def describe(self) -> str:
        """The range as a user reads it: ``> 0``, ``in [1, 25]``, ``an odd integer in [3, 255]``."""
        lo, hi = math.isfinite(self.lo), math.isfinite(self.hi)
        if lo and hi:
            text = f"in {'(' if self.lo_open else '['}{_num(self.lo)}, {_num(self.hi)}{')' if self.hi_open else ']'}"
        elif lo:
            text = f"{'>' if self.lo_open else '>='} {_num(self.lo)}"
        elif hi:
            text = f"{'<' if self.hi_open else '<='} {_num(self.hi)}"
        else:
            text = "a finite number"
        return f"an {self.parity} integer {text}" if self.parity else text

    def problem(self, value: float) -> str | None:
        """None when ``value`` is allowed, else what is wrong with it."""
        if isinstance(value, float) and not math.isfinite(value):
            return f"must be a finite number, got {value}"
        if isinstance(value, int) and abs(value) > INT32_MAX:
            return f"must be {self.describe()}, got {value:.3g} (beyond the int32 range)"
        below = value < self.lo or (self.lo_open and value == self.lo)
        above = value > self.hi or (self.hi_open and value == self.hi)
        odd_even = self.parity and (value % 2 == 1) != (self.parity == "odd")
        if below or above or odd_even:
            return f"must be {self.describe()}, got {value}"
        return None


def _num(x: float) -> str:
    """A bound as written in a message: ``100000``, ``0.5``, ``1e-06``."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e15 else f"{x:g}"


POS = Limit(0.0, lo_open=True)
NONNEG = Limit(0.0)
FINITE = Limit()
AT_LEAST_1 = Limit(1)
UNIT = Limit(0.0, 1.0)
SEED = NONNEG
ITERATIONS = Limit(0, MAX_ITERATIONS)

# "section.key" (or an fnmatch pattern, tried after the exact keys, in order) -> Limit. Every int / float
# field of Config needs an entry (tests/test_config.py checks); bool and option (Literal) fields are
# checked by type. A new field: add its line here.
LIMITS: dict[str, Limit] = {
    "synth.frames": Limit(1, 1_000_000),
    "synth.width": Limit(16, MAX_IMAGE_SIDE, parity="even"),
    "synth.height": Limit(16, MAX_IMAGE_SIDE, parity="even"),
    "synth.fov_x_deg": Limit(10.0, 120.0),
    "synth.baseline": POS,
    "synth.distance": POS,
    "synth.shading": UNIT,
    "synth.texture_wavelength_px": Limit(3.0),  # aliasing below 3 px
    "synth.segment_frames": AT_LEAST_1,
    "synth.seed": SEED,
    "synth.breathing_period": POS,
    "synth.dent_period": POS,
    "synth.heartbeat_period": POS,
    "synth.stride": AT_LEAST_1,
    "synth.heartbeat_radius": POS,
    "synth.heartbeat_amplitude": NONNEG,
    "synth.dent_radius": POS,
    "synth.fps": POS,
    "synth.track_step_px": POS,
    "synth.breathing_amplitude": NONNEG,
    "synth.dent_depth": NONNEG,
    "synth.relief": NONNEG,
    "synth.speed": NONNEG,
    "synth.noise_sigma": NONNEG,
    "tracking.window": Limit(2, 10_000),
    "tracking.cell_px": Limit(1, MAX_IMAGE_SIDE),
    "tracking.corner_quality": Limit(0.0, 1.0, lo_open=True),
    "tracking.corner_block": Limit(1, 31),
    "tracking.win_size": Limit(3, 255, parity="odd"),
    "tracking.pyramid_levels": Limit(0, 16),
    "tracking.min_eig": NONNEG,
    "tracking.mask_dilate_px": Limit(0, MAX_IMAGE_SIDE),
    "tracking.border_px": Limit(0, MAX_IMAGE_SIDE // 2),  # and < half the frame: t2m/frontend/tracking.py
    "tracking.normalize_sigma": Limit(0.0, 1.0),
    "tracking.*": POS,  # fb_max_px, fb_scale_px, photo_max, photo_scale
    "gate.tau": POS,  # rad; finite (inf would open the gate on every frame)
    "gate.min_flow_px": NONNEG,
    "gate.min_tracks": AT_LEAST_1,
    "gate.open_angle": POS,  # rad
    "gate.hysteresis": Limit(0.0, 1.0, lo_open=True),  # 1 = off
    "gate.significance": NONNEG,  # chi-square, 6 dof
    "gate.return_window": NONNEG,  # frames
    "gate.return_fraction": Limit(0.0, 1.0, lo_open=True, hi_open=True),
    "gate.envelope_margin": Limit(1.0, math.inf),
    "gate.return_min_tracks": AT_LEAST_1,
    "gate.return_min_nonrigid": NONNEG,
    "gate.return_max_loop": NONNEG,
    "align.max_iterations": Limit(1, 10_000_000),
    "align.confidence_level": Limit(0.0, 1.0, lo_open=True, hi_open=True),
    "align.irls_iterations": Limit(0, 10_000),
    "align.min_inliers": Limit(3),  # a rigid fit needs 3 points
    "align.*": POS,  # threshold, min_depth, max_depth, max_depth_jump
    "posegraph.relinearize_threshold": NONNEG,
    "posegraph.relinearize_skip": AT_LEAST_1,
    "posegraph.*": POS,  # sigmas (0 makes the system indeterminate) and kernel thresholds
    "odometry.extra_iterations": Limit(0, 10_000),
    "odometry.seed": SEED,
    "odometry.relocalise_keep": AT_LEAST_1,
    "run.map_tracking_steps": Limit(0, 10_000),
    "run.map_tracking_margin": NONNEG,
    "odometry.*": POS,  # hold sigmas
    "rectify.alpha": UNIT,
    "rectify.auto_mask_frames": Limit(1, 1000),
    "depth.block_size": Limit(1, 25, parity="odd"),
    "depth.p1": NONNEG,
    "depth.uniqueness": Limit(0, 100),
    "depth.speckle_window": Limit(0, 100_000),
    "depth.speckle_range": Limit(0, 1000),
    "depth.pre_filter_cap": Limit(1, 63),
    "depth.lr_max_diff": NONNEG,
    "depth.wls_lambda": NONNEG,
    "depth.*": POS,  # min_depth, max_depth, p2, wls_sigma
    "mapping.iterations": ITERATIONS,
    "mapping.iterations_first": ITERATIONS,
    "mapping.pose_iterations": ITERATIONS,
    "mapping.coarse_iterations": ITERATIONS,
    "mapping.coarse_iterations_first": ITERATIONS,
    "mapping.coarse_min_side": Limit(32, MAX_IMAGE_SIDE),
    "mapping.pose_alpha": Limit(0.0, 1.0, hi_open=True),
    "mapping.add_alpha": Limit(0.0, 1.0, lo_open=True),
    "mapping.add_error": UNIT,
    "mapping.seed_fill_px": Limit(0, MAX_IMAGE_SIDE),
    "mapping.init_opacity": Limit(0.0, 1.0, lo_open=True, hi_open=True),
    "mapping.prune_opacity": Limit(0.0, 1.0, hi_open=True),
    "mapping.min_valid_pixels": NONNEG,
    "mapping.seed": SEED,
    "mapping.freeze_visits": FINITE,
    "mapping.scale_factor": POS,
    "mapping.track_radius": POS,
    "mapping.track_max_disp": POS,
    "mapping.*_stride": AT_LEAST_1,
    "mapping.anchor_subsample": AT_LEAST_1,
    "mapping.converge_window": Limit(0, MAX_ITERATIONS),
    "mapping.lr_boost": Limit(1.0, 1000.0),
    "mapping.lr_boost_span": Limit(0.01, 100.0),
    "mapping.lr_boost_power": Limit(0.0, 10.0),
    "mapping.converge_rtol": UNIT,
    "mapping.converge_floor": NONNEG,
    "mapping.converge_min": Limit(1, MAX_ITERATIONS),
    "mapping.specular_*": UNIT,
    "mapping.anchor_k": AT_LEAST_1,
    "mapping.track_k": AT_LEAST_1,
    "mapping.max_*": AT_LEAST_1,  # max_gaussians, max_anchors
    "mapping.*": NONNEG,  # anchor_alpha, the loss weights w_*, the learning rates lr_*, freeze_slope
    "run.keyframe_every": Limit(1, 1_000_000),
    "run.keyframe_max_gap": AT_LEAST_1,
    "run.checkpoint_every": NONNEG,
    "run.keyframe_min_flow_px": NONNEG,
    "run.holdout_every": Limit(0, 1_000_000),
    "run.mesh_min_component": NONNEG,
    "run.sh_degree": Limit(0, 3),
    "run.async_queue": Limit(1, 1000),
    "run.async_max_lag": Limit(1, 100_000),
    "run.budget_exponent": UNIT,
    "run.*": POS,  # refine sigmas, mesh_voxel, mesh_trunc
    "monocular.depth_scale": NONNEG,  # 0 = automatic
    "monocular.min_points": Limit(6),  # PnP needs 6 points
    "monocular.fit_iterations": Limit(1, 1_000_000),
    "monocular.min_spread": NONNEG,
    "monocular.anchor_max_age": AT_LEAST_1,
    "monocular.seed": SEED,
    "monocular.*": POS,  # png_scale, first_median_depth, pnp_reproj_px, fit_threshold
}

# Pairs "a < b" checked after the single fields.
ORDERED: tuple[tuple[str, str], ...] = (
    ("depth.min_depth", "depth.max_depth"),
    ("depth.p1", "depth.p2"),
    ("align.min_depth", "align.max_depth"),
)

# String fields with a fixed set of values that are not Literal types (compared case-insensitively).
STRING_CHOICES: dict[str, tuple[str, ...]] = {"logging.level": ("DEBUG", "INFO", "WARNING", "ERROR")}

SECTIONS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Config))
_SECTION_OF: dict[type, str] = {typing.get_type_hints(Config)[name]: name for name in SECTIONS}


def limit_of(key: str) -> Limit | None:
    """The :data:`LIMITS` entry of ``"section.key"``: the exact key, else the first matching pattern."""
    if key in LIMITS:
        return LIMITS[key]
    return next((lim for pat, lim in LIMITS.items() if "*" in pat and fnmatch.fnmatchcase(key, pat)), None)


def _label(key: str, origins: dict[str, str] | None) -> str:
    """How an error names ``key``: ``FILE: key``, ``--set key=value`` (already naming it) or the key alone."""
    where = (origins or {}).get(key)
    if where is None:
        return key
    return where if where.startswith("-") else f"{where}: {key}"


def _rank(origin: str | None) -> int:
    """Which origin an error about two keys names: an option or ``--set`` over a file over the defaults."""
    return 0 if origin is None else 2 if origin.startswith("-") else 1


def _get(cfg: Config, key: str) -> Any:
    section, name = key.split(".", 1)
    return getattr(getattr(cfg, section), name)


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


@functools.lru_cache(maxsize=None)
def _cached_limit(key: str) -> Limit | None:
    return limit_of(key)


def validate_section(section: Any, origins: dict[str, str] | None = None) -> Any:
    """Check one section dataclass (e.g. ``cfg.depth``) against :data:`LIMITS`; return it or raise ConfigError."""
    prefix = _SECTION_OF[type(section)]
    hints = _hints(type(section))
    for f in dataclasses.fields(section):
        key, value, typ = f"{prefix}.{f.name}", getattr(section, f.name), hints[f.name]
        problem = None
        if typing.get_origin(typ) is typing.Literal:
            if value not in typing.get_args(typ):
                problem = f"expected one of {typing.get_args(typ)}, got {value!r}"
        elif key in STRING_CHOICES:
            if str(value).upper() not in STRING_CHOICES[key]:
                problem = f"expected one of {STRING_CHOICES[key]}, got {value!r}"
        elif typ == AutoFloat:
            if value != AUTO:
                problem = (_cached_limit(key) or FINITE).problem(value)
        elif typ in (int, float) and not isinstance(value, bool):
            problem = (_cached_limit(key) or FINITE).problem(value)
        if problem:
            raise ConfigError(f"{_label(key, origins)}: {problem}")
    return section


def _coerce(value: Any, typ: Any, where: str) -> Any:
    """Convert a YAML/CLI value to a field type, or raise ConfigError naming ``where``.

    An option field (a ``Literal`` of strings) is read as a string here; ``validate``
    checks the value against its choices (and every number against :data:`LIMITS`).
    """
    if typ == AutoFloat:
        if isinstance(value, str) and value.strip().lower() == AUTO:
            return AUTO
        return _number(value, float, f"{where} (a number or {AUTO!r})")
    if typing.get_origin(typ) is typing.Literal:
        typ = str
    if typ is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "yes", "on", "1", "false", "no", "off", "0"):
            return value.lower() in ("true", "yes", "on", "1")
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if typ in (int, float):
        return _number(value, typ, where)
    if typ is str:
        if isinstance(value, (dict, list)):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return str(value)
    return value


def _number(value: Any, typ: type, where: str) -> Any:
    """``value`` as an int or float; a whole float (``1e30``, ``2.0``) is an integer, its size is LIMITS' job."""
    kind = "an integer" if typ is int else "a number"
    if isinstance(value, bool) or isinstance(value, (dict, list)) or value is None:
        raise ConfigError(f"{where}: expected {kind}, got {value!r}")
    try:
        number = float(value) if isinstance(value, str) else value  # YAML reads "1e5" (no dot) as a string
        if typ is float:
            return float(number)
        if isinstance(number, float):
            if not math.isfinite(number):
                raise ConfigError(f"{where}: expected {kind}, got {value!r}")
            if not number.is_integer():
                raise ConfigError(f"{where}: expected {kind}, got {value!r} (not a whole number)")
        return int(number)
    except (TypeError, ValueError, OverflowError):
        raise ConfigError(f"{where}: expected {kind}, got {value!r}") from None


def _apply(cfg: "Config", updates: dict[str, Any], origin: str, origins: dict[str, str]) -> None:
    """Set ``updates`` (section -> key -> value) on ``cfg``; ``origins[section.key] = origin`` for each."""
    sections = {f.name for f in dataclasses.fields(cfg)}
    for section, values in updates.items():
        if section not in sections:
            raise ConfigError(f"{origin}: unknown section {section!r} (known: {', '.join(sorted(sections))})")
        if not isinstance(values, dict):
            raise ConfigError(f"{_label(section, {section: origin})}: expected a mapping of keys, got {values!r}")
        obj = getattr(cfg, section)
        hints = _hints(type(obj))
        for key, value in values.items():
            dotted = f"{section}.{key}"
            label = _label(dotted, {dotted: origin})
            if key not in hints or not any(f.name == key for f in dataclasses.fields(obj)):
                known = ", ".join(sorted(f.name for f in dataclasses.fields(obj)))
                raise ConfigError(f"{label}: unknown key (known in {section}: {known})")
            setattr(obj, key, _coerce(value, hints[key], label))
            origins[dotted] = origin


def update_from_dict(cfg: Config, data: dict[str, Any], where: str = "config",
                     origins: dict[str, str] | None = None) -> Config:
    """Apply a nested mapping of overrides to ``cfg`` in place and return it.

    Args:
        where: named in errors (a file, ``--set KEY=VALUE``).
        origins: filled with ``"section.key" -> where`` for each value set.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of sections, got {type(data).__name__}")
    _apply(cfg, data, where, origins if origins is not None else {})
    return cfg


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, key: Any, line: int):
        super().__init__(f"duplicate key {key!r}")
        self.key, self.line = key, line


class _UniqueKeyLoader(yaml.SafeLoader):
    """yaml.SafeLoader that refuses a key given twice in one mapping (PyYAML keeps the last one silently)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict:
        seen: set = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if not isinstance(key, str | int | float | bool):
                continue  # unhashable keys: left to construct_mapping's own error
            if key in seen:
                raise _DuplicateKey(key, key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def _read_yaml(p: Path) -> Any:
    """The YAML document of a config file, or a ConfigError naming it (a key given twice is an error too)."""
    if not p.is_file():
        raise ConfigError(f"{p}: configuration file not found (or name a packaged one: "
                          f"{', '.join(packaged_configs())})")
    try:
        return yaml.load(p.read_bytes().decode("utf-8-sig"), Loader=_UniqueKeyLoader) or {}
    except _DuplicateKey as exc:
        raise ConfigError(f"{p}: key {exc.key!r} given twice (line {exc.line}); each key once") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text (byte {exc.start}); a configuration is a YAML text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{p}: not valid YAML{at} ({exc.__class__.__name__})") from None
    except (OSError, RecursionError, ValueError) as exc:
        raise ConfigError(f"{p}: cannot read ({getattr(exc, 'strerror', None) or exc.__class__.__name__})") from None


_DEFAULT_CACHE: dict[tuple[int, int], Any] = {}


def _default_yaml() -> Any:
    """``configs/default.yaml`` parsed once per version of the file (pure-Python YAML takes ~0.1 s)."""
    st = DEFAULT_CONFIG.stat()
    key = (st.st_mtime_ns, st.st_size)
    if key not in _DEFAULT_CACHE:
        _DEFAULT_CACHE.clear()
        _DEFAULT_CACHE[key] = _read_yaml(DEFAULT_CONFIG)
    return copy.deepcopy(_DEFAULT_CACHE[key])


def parse_override(item: str) -> dict[str, Any]:
    """``"section.key=value"`` -> ``{section: {key: value}}`` (value parsed as a YAML scalar)."""
    dotted, sep, raw = item.partition("=")
    parts = dotted.strip().split(".")
    if not sep or len(parts) != 2 or not all(parts):
        raise ConfigError(f"--set {item!r}: expected section.key=value")
    try:
        value = yaml.safe_load(raw) if raw.strip() != "" else ""
    except (yaml.YAMLError, ValueError, RecursionError):
        value = raw
    return {parts[0]: {parts[1]: value}}


def packaged_configs() -> list[str]:
    """Names of the configurations shipped inside the package (``--config NAME``): ``default``, ``real``, ..."""
    return sorted(p.stem for p in DEFAULT_CONFIG.parent.glob("*.yaml"))


def resolve_config_path(path: str | Path) -> Path:
    """``--config``'s value as a file: an existing path as given, else a packaged configuration by name.

    ``real``, ``real.yaml`` and ``configs/real.yaml`` (the repository path, which means nothing after
    ``pip install``) name ``t2m/configs/real.yaml`` when no such file exists where t2m runs. Anything
    else is returned unchanged (the reader names it as missing, listing the packaged names).
    """
    p = Path(path)
    if p.exists():
        return p
    name = p.name[: -len(p.suffix)] if p.suffix in (".yaml", ".yml") else p.name
    packaged = DEFAULT_CONFIG.parent / f"{name}.yaml"
    if packaged.is_file() and (p.parent == Path(".") or p.parent.name == "configs"):
        return packaged
    return p


def load_config(path: str | Path | None = None, overrides: typing.Sequence[str] = ()) -> Config:
    """Defaults, then ``configs/default.yaml`` (if shipped), then ``path``, then overrides; validated.

    Args:
        path: a YAML file with a subset of the sections, a packaged configuration by name
            (:func:`resolve_config_path`: ``real``, ``synthetic``, ``default``), or None.
        overrides: ``"section.key=value"`` strings (values parsed as YAML scalars).

    Raises:
        ConfigError: naming the file or the ``--set`` and the key: unreadable or non-UTF-8 file, bad
            YAML, unknown section or key, a value of the wrong type or outside :data:`LIMITS`.
    """
    cfg, origins = Config(), {}
    if DEFAULT_CONFIG.exists():
        update_from_dict(cfg, _default_yaml(), where=str(DEFAULT_CONFIG))
    if path is not None:
        path = resolve_config_path(path)
        update_from_dict(cfg, _read_yaml(Path(path)), where=str(path), origins=origins)
    for item in overrides:
        update_from_dict(cfg, parse_override(item), where=f"--set {item}", origins=origins)
    return cfg.validate(origins)


#: Pixels of the size the mapping defaults are tuned at (320 x 256); ``run.mapping_scaling: auto`` scales above it.
REFERENCE_PIXELS = 320 * 256


def scale_mapping_to_size(cfg: Config, width: int, height: int) -> Config:
    """The configuration the mapper of a ``width`` x ``height`` run uses (``run.mapping_scaling``).

    With ``auto`` and ``r = width * height / REFERENCE_PIXELS > 1``, the Gaussian budget
    grows as ``max_gaussians * r ** a`` (``a = run.budget_exponent``) and the seeding and
    growth strides as ``stride * r ** ((1 - a) / 2)`` (rounded, never below the configured
    one), so the first frame seeds the same share of the budget as at 320 x 256: a = 1
    keeps the density (every pixel as many Gaussians), a = 0 the count (coarser ones),
    a = 0.5 (default) grows the budget with the image's side. At 640 x 512 (r = 4):
    2 x max_gaussians (80000 by default), stride 4. At or below 320 x 256, or with ``fixed``, ``cfg`` itself
    is returned; otherwise a copy (the run's own configuration, saved as given, is not
    changed: ``WS/config.yaml`` read back scales again, not twice).
    """
    r = int(width) * int(height) / REFERENCE_PIXELS
    if cfg.run.mapping_scaling == "fixed" or r <= 1.0:
        return cfg
    a = float(cfg.run.budget_exponent)
    out = copy.deepcopy(cfg)
    m = out.mapping
    m.max_gaussians = min(INT32_MAX, int(round(m.max_gaussians * r ** a)))
    f = r ** ((1.0 - a) / 2.0)
    m.seed_stride = max(m.seed_stride, int(round(m.seed_stride * f)))
    m.add_stride = max(m.add_stride, int(round(m.add_stride * f)))
    return out


def save_config(cfg: Config, path: str | Path) -> None:
    """Write the resolved configuration as YAML (atomically)."""
    from t2m.io.workspace import atomic_write_text

    atomic_write_text(path, yaml.safe_dump(cfg.to_dict(), sort_keys=False))
