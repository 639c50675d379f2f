"""``t2m run`` on four real in-vivo stereo frames (tests/data/hamlyn6_small, 320×240; see its PROVENANCE.md).

What a person checks on real footage: the run ends without a traceback, the
camera moves the way the depth says it did (000000 → 000001 the view zooms
out: the tissue is farther, so the camera went back along its optical axis),
and the renders keep the input's fine structure (the render/input
gradient-energy ratio on tissue, t2m.eval.image_metrics.gradient_energy_ratio,
stays above a bound on the mapped frames), with the default configuration.
"""

from pathlib import Path

import numpy as np
import pytest

from t2m.config import DEFAULT_CONFIG, load_config
from t2m.eval.image_metrics import gradient_energy_ratio, masked_psnr
from t2m.pipeline import Pipeline

DATA = Path(__file__).parent / "data" / "hamlyn6_small"


def _run(ws: Path, config: Path | None = None):
    from t2m.io.depth import read_workspace_depth
    from t2m.io.trajectory import read_tum

    cfg = load_config(config, ["run.checkpoint_every=0", "logging.progress=false"])
    pipe = Pipeline(DATA, ws, cfg)
    seen = {}

    def on_frame(rec):
        t, frame, res = pipe.stage.last
        mask = np.asarray(frame.mask, bool) if frame.mask is not None else np.ones(frame.left.shape[:2], bool)
        assert res.render is not None, rec.status  # every frame of this clip is mapped (none skipped)
        seen[rec.frame] = {"status": rec.status, "sharp": gradient_energy_ratio(res.render, frame.left, mask),
                           "psnr": masked_psnr(res.render, frame.left, mask), "mask": mask}

    summary = pipe.run(on_frame=on_frame)
    traj = read_tum(ws / "trajectory.tum")
    depth = {t: read_workspace_depth(ws, t) for t in seen}
    return summary, seen, traj, depth


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("hamlyn6_small"))


@pytest.fixture(scope="module")
def run_real(tmp_path_factory):
    return _run(tmp_path_factory.mktemp("hamlyn6_small_real"), DEFAULT_CONFIG.parent / "real.yaml")


def test_runs_every_frame(run):
    summary, seen, _, _ = run
    assert summary["frames"] == 4 and sorted(seen) == [0, 1, 2, 3]
    assert all(np.isfinite(s["psnr"]) for s in seen.values())


def test_trajectory_moves_back_as_the_depth_says(run):
    _, seen, traj, depth = run
    T = traj[1] if isinstance(traj, tuple) else traj.T_w_c
    T = np.asarray(T)
    # camera 0 is the world; frame 1's camera centre in camera 0's frame
    t01 = (np.linalg.inv(T[0]) @ T[1])[:3, 3]
    d0 = np.median(depth[0][(depth[0] > 0) & seen[0]["mask"]])
    d1 = np.median(depth[1][(depth[1] > 0) & seen[1]["mask"]])
    assert d1 - d0 > 0.005  # the tissue is farther in frame 1 (the view zooms out)
    assert t01[2] < 0  # so the camera went back
    assert 0.3 * (d1 - d0) < -t01[2] < 3.0 * (d1 - d0)  # by about as much as the depth grew
    # the rest frame 000002 -> 000003 barely moves
    t23 = (np.linalg.inv(T[2]) @ T[3])[:3, 3]
    assert np.linalg.norm(t23) < 0.3 * np.linalg.norm(t01)


def test_renders_stay_sharp(run):
    _, seen, _, _ = run
    for t, s in seen.items():
        assert s["sharp"] > SHARP_MIN, (t, s["sharp"], s["status"])


def test_the_real_footage_profile_maps_sharper_and_closer(run, run_real):
    """configs/real.yaml (docs/real-data.md, "Settings for real footage"): every frame above the bound, and
    the later frames sharper and closer to their input than with the defaults (measured 2026-12-23, one
    thread: sharpness 0.71 / 0.68 / 0.80 against 0.70 / 0.48 / 0.60, PSNR 40.5 / 38.4 / 41.7 against
    40.1 / 27.9 / 27.9)."""
    _, seen, _, _ = run
    summary, real, _, _ = run_real
    assert summary["frames"] == 4 and sorted(real) == [0, 1, 2, 3]
    assert all(s["sharp"] > SHARP_MIN for s in real.values()), {t: s["sharp"] for t, s in real.items()}
    later = (1, 2, 3)
    assert np.mean([real[t]["sharp"] for t in later]) > np.mean([seen[t]["sharp"] for t in later])
    assert np.mean([real[t]["psnr"] for t in later]) > np.mean([seen[t]["psnr"] for t in later]) + 1.0


# mapping.lr_boost (2026-12-15): 0.86 / 0.52 / 0.65 / 0.79 on frames 0-3 (0.68 / 0.38 / 0.41 / 0.49 before it)
SHARP_MIN = 0.45
