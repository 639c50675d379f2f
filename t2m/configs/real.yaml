# Reconstruction of real footage (measured on hamlyn6 at 640x480: docs/real-data.md, "Settings for
# real footage"). Pass with --config configs/real.yaml (an overlay on configs/default.yaml).
#
# Against the defaults there: training PSNR 39.95 -> 42.86 dB, render sharpness 0.672 -> 0.730
# (frames >= 0.7: 8 -> 13 of 22), held-out PSNR 27.22 -> 27.07 dB, 1.7x less time per frame
# (52.7 instead of 86.4 steps). The price: the map is no longer a tracker - free Gaussians
# explain the tissue motion instead of the deformation (3D tracking through the map on the
# synthetic scenes: 2.0 mm instead of 1.0; the deformation worth +0.7 dB instead of +3.7;
# docs/mapper.md, "Tracking through the map"). Keep the defaults where tracks are read out of the
# map or the deformation is what is studied.
mapping:
  freeze_visits: 480.0      # visit weighting: a Gaussian is held after 646 visible steps (default: 267)
  seed_stride: 3            # one Gaussian per 3rd pixel at every size (the default scales it to 4 at 640x480)
  add_stride: 3
  max_gaussians: 77460      # the budget the default gives 640x480, at every size
run:
  mapping_scaling: fixed    # the strides and the budget above as given, whatever the image size
