# Settings for t2m's own synthetic scenes (`t2m synth`), used by the tests, the
# demo and the benchmarks. Pass with --config configs/synthetic.yaml.
#
# The motion gate's τ is scene-dependent (the paper sets it "empirically"; the
# public Track2Map code uses magnitude-weighted directions and per-sequence
# thresholds between 0.34 and 0.65). On our synthetic scenes breathing makes
# the flow of camera-static frames almost isotropic (σθ ≥ 1.19 with magnitude
# weighting over 4 seeds × 59 frames) while moving frames have a median σθ of
# 0.28 but reach 1.0 when the camera moves along its optical axis; τ = 1.1
# separates them (≈ 95 % of frames right, against 86 % at τ = 0.38).
# docs/frontend-motion.md has the distributions.
gate:
  tau: 1.1
  weighting: magnitude
