# t2m default configuration. Every key is documented on its dataclass in
# t2m/config.py; a file passed with --config may hold any subset of these, and
# `--set section.key=value` overrides single values on the command line.

synth:
  frames: 60                # number of stereo frames
  width: 320                # image width, px
  height: 256               # image height, px
  fov_x_deg: 70.0           # horizontal field of view, degrees
  baseline: 0.005           # stereo baseline, m
  distance: 0.06            # camera-to-tissue distance at rest, m
  deform: tool              # none | breathing | tool
  motion: intermittent      # static | moving | intermittent
  breathing_amplitude: 0.002  # peak breathing displacement, m
  breathing_period: 40.0    # frames
  dent_depth: 0.004         # maximum tool dent depth, m
  dent_radius: 0.008        # dent radius, m
  dent_period: 30.0         # period of the dent depth oscillation, frames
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
  fps: 25.0                 # frame rate written into the .mp4

logging:
  level: INFO
  progress: true
