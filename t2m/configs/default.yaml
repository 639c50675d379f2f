# t2m default configuration. Every key is documented on its dataclass in
# t2m/config.py; a file passed with --config may hold any subset of these, and
# `--set section.key=value` overrides single values on the command line.

synth:
  frames: 60                # number of stereo frames
  stride: 1                # keep every stride-th frame of a stride-times longer sequence
  width: 320                # image width, px
  height: 256               # image height, px
  fov_x_deg: 70.0           # horizontal field of view, degrees
  baseline: 0.005           # stereo baseline, m
  distance: 0.06            # camera-to-tissue distance at rest, m
  deform: tool              # none | breathing | tool
  motion: intermittent      # static | moving | intermittent
  breathing_amplitude: 0.002  # peak breathing displacement, m
  breathing_period: 100.0   # frames (4 s at 25 fps: 15 breaths per minute)
  dent_depth: 0.004         # maximum tool dent depth, m
  dent_radius: 0.008        # dent radius, m
  dent_period: 30.0         # period of the dent depth oscillation, frames
  heartbeat_amplitude: 0.003 # heartbeat: peak slide of the beating patch along the surface, m
  heartbeat_period: 14.0    # heartbeat: frames per beat (out and back)
  heartbeat_radius: 0.03    # heartbeat: radius of the patch's rigid core, m (an 8 mm rim fades out)
  relief: 0.003             # amplitude of the largest surface bump, m
  shading: 0.25             # world-fixed diffuse shading strength (0 = albedo only)
  texture_wavelength_px: 6.0  # shortest texture wavelength at rest, px
  track_step_px: 16.0       # GT track grid spacing at rest, px
  segment_frames: 10        # frames per static / moving segment
  speed: 0.0006             # camera speed while moving, m per frame
  noise_sigma: 0.00784313725490196  # image noise std on written frames (2/255)
  seed: 0
  distort: false
  pngs: false
  mono: false               # also write OUT/mono/: left view + "learned" depth maps
  fps: 25.0                 # frame rate written into the .mp4

logging:
  level: INFO
  progress: true

tracking:
  window: 8                 # frames in the sliding window (paper: CoTracker3 online)
  cell_px: 16               # seeding grid cell, px
  grid_queries: true        # seed a cell centre when it has no corner
  corner_quality: 0.01      # corner min-eigenvalue >= this x the strongest
  corner_block: 3           # structure-tensor block, px
  win_size: 21              # LK window, px (odd)
  pyramid_levels: 3         # LK pyramid levels
  min_eig: 0.0001           # LK minEigThreshold
  fb_max_px: 1.0            # forward-backward error that kills a track, px
  fb_scale_px: 0.5          # confidence exp(-0.5 (e_fb / scale)^2)
  photo_max: 0.1            # LK intensity residual that kills a track (grey 0..1)
  photo_scale: 0.05         # confidence exp(-e_photo / scale)
  mask_dilate_px: 3         # tool mask growth before rejecting points, px
  border_px: 4              # image border without tracks, px
  normalize_sigma: 0.2      # LK on grey with local mean/contrast removed (Gaussian sigma / image width; 0 = raw)

gate:
  mode: rigid               # rigid: robust rigid fit to the lifted tracks | sigma_theta: paper eq. 1
  open_angle: 0.002         # rigid: open when the fitted motion's flow exceeds open_angle * f, rad
  hysteresis: 0.15          # rigid: the frame after a move opens from hysteresis * open_angle (1 = off)
  significance: 22.46       # rigid: chi-square (6 dof) of the fit against identity to open (p = 1e-3)
  tau: 0.38                 # sigma_theta: g_t = [sigma_theta <= tau] (paper eq. 1)
  weighting: uniform        # uniform | magnitude | confidence | magnitude_confidence
  min_flow_px: 0.1          # median flow below this: camera static, px
  min_tracks: 10            # fewer correspondences: gate closed, pose held
  return_window: 60         # frames an excursion from rest may take to return and count as tissue motion (0 = off)
  return_fraction: 0.35     # returned: the displacement against the rest frame back below this share of its peak
  envelope_margin: 1.5      # later excursions below margin * the largest returned one stay closed
  return_min_tracks: 20     # tracks alive since the rest frame needed to measure a return
  return_min_nonrigid: 0.1  # returned excursions count as tissue if their residual / rigid flow is this high ...
  return_max_loop: 0.2      # ... and their path encloses at most this x peak^2 (a camera circling back loops)

align:
  threshold: auto           # inlier distance, m (auto: 0.7 px of disparity at the first frame's median depth)
  max_iterations: 1000      # RANSAC hypotheses cap
  confidence_level: 0.999   # adaptive RANSAC confidence
  kernel: huber             # huber | cauchy | none
  irls_iterations: 10       # IRLS rounds
  min_inliers: 12           # fewer inliers: degenerate
  sampler: pycolmap         # pycolmap | ransac
  min_depth: auto           # lifted points nearer are invalid, m (auto: depth.min_depth)
  max_depth: auto           # lifted points farther are invalid, m (auto: depth.max_depth)
  max_depth_jump: 0.05      # relative 2x2 depth spread marking an edge
  refine: reprojection      # reprojection (LM on the inliers' 2D error after the 3D fit) | none

posegraph:
  anchor_sigma: 1.0e-06     # first-frame prior, m and rad
  static_sigma: 1.0e-06     # zero-motion factor when g_t = 0, m and rad
  odometry_kernel: huber    # huber | cauchy | none
  odometry_kernel_k: 1.345  # whitened units
  min_sigma_trans: 1.0e-05  # odometry sigma floor, m
  min_sigma_rot: 0.0001     # odometry sigma floor, rad
  prior_sigma_trans: 0.001  # pose-prior sigma, m
  prior_sigma_rot: 0.01     # pose-prior sigma, rad
  prior_kernel: huber       # huber | cauchy | none
  prior_kernel_k: 1.345     # whitened units
  relinearize_threshold: 0.001  # iSAM2
  relinearize_skip: 1       # iSAM2

rectify:
  alpha: 0.0                # stereoRectify free scaling: 0 = only valid pixels, 1 = all source pixels
  auto_mask: true           # black/constant borders and circular vignette masked like the tool (WS/image_mask.png)
  auto_mask_frames: 8       # first frames the border detection looks at
  mask_polarity: auto       # nonzero in masks/ = tissue | tool (EndoNeRF) | auto (tool in an EndoNeRF folder)

depth:
  min_depth: auto           # nearest depth searched and kept, m (auto: disparity of 1/6 image width)
  max_depth: auto           # farthest depth kept, m (auto: 1/3 of the first frame's smallest disparity)
  block_size: 5             # SGBM block side, px (odd)
  p1: 8.0                   # SGBM P1 per block pixel
  p2: 32.0                  # SGBM P2 per block pixel
  uniqueness: 5             # SGBM uniqueness ratio, %
  speckle_window: 100       # largest speckle removed, px
  speckle_range: 2          # disparity spread in a speckle, px
  pre_filter_cap: 63        # SGBM derivative clip
  mode: sgbm_3way           # sgbm | sgbm_3way | hh | hh4
  lr_check: right           # right (right-view matcher) | internal (SGBM disp12MaxDiff) | off
  lr_max_diff: 1.0          # px
  wls: true                 # WLS disparity filter
  wls_lambda: 1000.0        # WLS smoothness
  wls_sigma: 1.0            # WLS colour sensitivity
  pair_check: true          # per frame: identical or swapped left/right views -> warning, no depth

odometry:
  use_gate: true            # false: the no-gating ablation
  hold_sigma_trans: 0.01    # loose zero-motion factor when a frame is held, m
  hold_sigma_rot: 0.1       # the same, rad
  extra_iterations: 0       # extra iSAM2 iterations per frame
  seed: 0                   # RANSAC sampling seed
  relocalise: true          # tracks lost or alignment failed: SIFT matches against recent frames
  relocalise_keep: 4        # recent frames with a measured pose kept to relocalise against

mapping:
  iterations: 100           # cap on the Adam iterations per frame after the first (converge_window stops earlier)
  iterations_first: 200     # Adam iterations on the first frame (scene only)
  pose_iterations: 0        # pose-only iterations before the joint ones when delta-xi is optimised (0: joint only)
  pose_alpha: 0.95          # pose-only iterations: only pixels rendered with alpha above this (no holes)
  seed_stride: 3            # first frame: one Gaussian per 3rd pixel per axis on tissue
  add_stride: 3             # later frames: stride of added Gaussians
  add_alpha: 0.9            # add where the rendered alpha is below this (on tissue)
  add_fill: true            # new Gaussians there get the opacity that lifts the pixel to add_alpha: fill, not cover
  add_error: 0.1            # > 0: also add where the render's colour is off by more than this (0..1)
  seed_fill_px: 8           # > 0: seed/grow tissue pixels without depth at the nearest valid depth within this, px
  refine_coarse: 2.0        # > 0: replace Gaussians larger than this x a new one's size in the current view
  init_opacity: 0.8         # opacity of new Gaussians
  scale_factor: 0.8         # scale = this x sqrt(mean squared 3-NN distance)
  prune_opacity: 0.005      # remove Gaussians below this opacity
  max_gaussians: 40000      # cap at 320x256 (longest unseen dropped first); x r^budget_exponent above it (run.*)
  anchor_subsample: 64      # one anchor per 64 Gaussians
  anchor_k: 4               # nearest anchors per Gaussian (paper eq. 5)
  anchor_alpha: 45.0        # alpha of eq. 5, 1/m
  max_anchors: 4000         # no new anchors beyond this
  deform_init: tracks       # tracks (paper eqs. 4-5) | zero
  track_k: 4                # tracked points attached per anchor
  track_radius: 0.004       # anchor-to-track attachment radius, m
  track_max_disp: 0.01      # larger lifted track displacements are outliers, m
  w_color: 5.0              # L1 photometric
  w_depth: 10.0             # L1 depth, per metre
  w_rigid: 40.0             # local rigidity, per metre
  w_iso: 100.0              # isometry, per metre
  w_rot: 1.0                # rotation consistency
  w_trk: 0.45               # L_trk, per pixel
  w_pose_prior: 0.25        # w_reg |delta-xi|^2
  lr_means: 1.6e-05         # m
  lr_translation: 5.0e-05   # anchor translations, m
  lr_dquat: 0.001           # anchor quaternion offsets
  lr_f_dc: 0.0025           # SH DC colour
  lr_scales: 0.005          # log scales
  lr_quats: 0.001           # Gaussian rotations
  lr_opacity: 0.01          # opacity logits
  lr_pose_trans: 2.5e-05    # delta-xi rho, m (Adam moves ~lr per step)
  lr_pose_rot: 0.00025      # delta-xi phi, rad
  lr_pose_joint: 1.0        # pose rates times this in the joint (scene + pose) iterations; 0 = fixed there
  lr_boost: 16.0            # first frame: scene rates start at this x, falling geometrically to 1x ...
  lr_boost_span: 1.5        # ... at this x the frame's iteration cap
  lr_boost_power: 2.0       # later frames start at (photometric L1 / the first frame's final) ^ this, <= lr_boost
  freeze_visits: 100.0      # visit weighting centre, iterations (on the gradient: frozen from this + 166 on)
  freeze_slope: 0.1         # visit weighting slope, 1/iteration
  freeze_on: gradient       # gradient (predecessor; under Adam an on/off switch) | update (scales each step)
  freeze_params: all        # all | means (only the centres held; colour, size, opacity, rotation free)
  min_valid_pixels: 64      # fewer valid tissue pixels: frame adds and moves nothing
  converge_window: 10       # > 0: stop a frame's mapping when the scene loss fell < converge_rtol over this many iterations
  converge_rtol: 0.01       # relative decrease of the scene loss (pose terms excluded) over converge_window: converged
  converge_floor: 1.25      # > 0: also stop (after converge_min) at this x the first frame's photometric L1
  converge_min: 10          # iterations before converge_floor may stop a frame
  coarse_iterations: 10     # a later frame's first iterations on the 2x2-averaged frame (0 = all at full size)
  coarse_iterations_first: 150  # the same on the first frame (of its iterations_first)
  coarse_ratio: 2.0         # a later frame's coarse iterations only when its photometric L1 >= this x the floor's
  coarse_min_side: 400      # no coarse iterations for images with a shorter side than this, px (320x256: none)
  exposure: false           # per-frame affine exposure (gain, bias per channel), optimised with the frame
  w_exposure: 1.0           # its regulariser |(log gain, bias)|^2
  lr_exposure: 0.01         # Adam lr of the exposure parameters
  specular: false           # leave specular highlights out of the photometric/depth losses and seeding
  specular_value: 0.9       # highlight: HSV value at least this ...
  specular_saturation: 0.3  # ... and HSV saturation at most this
  no_pose_opt: false        # ablation: no pose refinement
  no_gating: false          # ablation: refine the pose whatever the gate
  no_deformation: false     # ablation: rigid scene
  seed: 0                   # anchor sampling seed
  device: cpu               # torch device of the mapper: cpu | cuda | auto (cuda if torch sees a GPU); --device
  record_deformation: true  # keep each mapped frame's anchor state: WS/deformation.npz (t2m render/export --frame)

run:
  keyframe_every: 1         # process every k-th frame of the range
  keyframe_min_flow_px: 0.0 # > 0: map only frames whose tracks moved this far since the last mapped one, px
  keyframe_max_gap: 10      # ... but at least every this many processed frames
  holdout_every: 0          # > 0: every k-th processed frame (not the first) is rendered and scored, not mapped (EndoNeRF: 8)
  checkpoint_every: 10      # checkpoint every this many processed frames (0 = never)
  refine_sigma_trans: 0.0002  # sigma of the mapper's refined pose in the pose graph, m
  refine_sigma_rot: 0.002   # the same, rad
  map_tracking_steps: 60    # a lost frame: pose-only Adam steps against the map from the constant-velocity guess (0 = off)
  map_tracking_margin: 3.0  # ... accepted when its PSNR is within this of the recent mapped frames', dB
  save_renders: true        # WS/renders/NNNNNN.png
  save_render_depth: false  # WS/renders/depth/NNNNNN.npy, rendered depth (float32 m) for `t2m eval`'s depth metrics
  mesh_voxel: auto          # TSDF voxel of mesh.ply, m (auto: the map's median depth / 60)
  mesh_trunc: auto          # TSDF truncation, m (auto: 4 voxels)
  mesh_min_component: 100   # mesh.ply: drop connected components of fewer triangles (floaters; 0 = keep all)
  sh_degree: 0              # gaussians.ply SH degree (3: zero f_rest_0..44, as Inria-derived loaders expect)
  mapping_mode: sync        # sync: map every frame in the loop (deterministic, --resume) | async: background worker
  async_queue: 1            # async: keyframes waiting for the mapper at most
  async_full: skip_static   # async, keyframe due, queue full: skip_static (render only if the camera rested) | skip | wait
  async_max_lag: 4          # async: frames the front end may run ahead of the mapper before it waits
  mapping_scaling: auto     # auto: above 320x256, Gaussian budget x r^budget_exponent, strides x r^((1-e)/2) | fixed
  budget_exponent: 0.5      # r = pixels / (320x256); 0.5: 640x512 -> 2x max_gaussians, stride 4

monocular:
  enabled: false            # left view only, depth maps from depth_dir (--monocular)
  depth_dir: ""             # one map per frame: NNNNNN.npy or 16-bit NNNNNN.png (--depth-dir)
  depth_kind: metric        # metric | relative | inverse-relative (--depth-kind)
  depth_scale: 0.0          # first frame's scale (--depth-scale); 0 = first frame median depth first_median_depth
  png_scale: 0.001          # map value of one 16-bit PNG count
  first_median_depth: 0.06  # m, with depth_scale 0 (relative kinds)
  min_points: 20            # anchored tracks needed to fit a frame's scale and shift
  pnp_reproj_px: 2.0        # PnP RANSAC inlier reprojection error, px
  fit_threshold: 0.03       # RANSAC inlier bound on the relative depth residual
  fit_iterations: 200       # RANSAC samples of the affine fit
  min_spread: 0.02          # relative spread of the map at the anchors below this: scale-only fit
  anchor_max_age: 8         # frames after which a track's 3D anchor is renewed
  seed: 0
