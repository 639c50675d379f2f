# Settings for t2m's own synthetic scenes (`t2m synth`), used by the tests, the
# demo and the benchmarks. Pass with --config configs/synthetic.yaml.
#
# The motion gate: the default rigid mode (t2m/configs/default.yaml) needs no
# per-scene setting (docs/frontend-motion.md). The values below are for the
# paper's eq. 1 (`--set gate.mode=sigma_theta`, the ablations): its τ is
# scene-dependent (the paper sets it "empirically"; the public Track2Map code
# uses magnitude-weighted directions and per-sequence thresholds 0.34–0.65). On
# our synthetic scenes breathing makes the flow of camera-static frames almost
# isotropic (σθ ≥ 1.19 with magnitude weighting over 4 seeds × 59 frames) while
# moving frames have a median σθ of 0.28 but reach 1.0 when the camera moves
# along its optical axis; τ = 1.1 separates them best for eq. 1.
gate:
  tau: 1.1
  weighting: magnitude
