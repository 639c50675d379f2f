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
  segment_frames: 10        # frames per static / moving segment
  speed: 0.0006             # camera speed while moving, m per frame
  noise_sigma: 0.00784313725490196  # image noise std on written frames (2/255)
  seed: 0
  distort: false
  pngs: false

logging:
  level: INFO
  progress: true
