"""Motion gate (paper eq. 1): the statistic, its undefined cases, and classification on synthetic scenes."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.errors import InputError
from t2m.frontend.gate import circular_std, motion_gate
from t2m.frontend.tracking import LKTracker

PAPER_TAU = 0.38
# On t2m's synthetic scenes (radial breathing flow while static) the σθ of
# static frames is >= 1.19 rad (magnitude-weighted) and moving frames mostly
# far below; τ = 1.1 with magnitude weighting separates them (see
# docs/frontend-motion.md for the distributions and why not 0.38).
SYNTH_TAU = 1.1
MIN_ACCURACY = 0.95  # issue 3 acceptance
SEEDS = (0, 1)


def test_eq1_known_values():
    rng = np.random.default_rng(0)
    prev = rng.uniform(0, 300, (200, 2))
    # a common translation: every direction equal, R = 1, σθ = 0
    r = motion_gate(prev, prev + [1.5, -0.5])
    assert r.gate and r.reason == "moving" and r.sigma_theta < 1e-6 and r.R == pytest.approx(1.0)
    # directions of the form θ0 ± δ in equal parts: R = cos δ exactly
    d = 0.6
    ang = np.where(np.arange(200) % 2 == 0, 0.3 + d, 0.3 - d)
    r = motion_gate(prev, prev + 2.0 * np.stack([np.cos(ang), np.sin(ang)], 1))
    assert r.R == pytest.approx(np.cos(d), abs=1e-12)
    assert r.sigma_theta == pytest.approx(np.sqrt(-2 * np.log(np.cos(d))), abs=1e-12)
    assert not r.gate and r.reason == "dispersed"  # σθ = 0.85 > 0.38
    # uniform directions: R ≈ 0, σθ large, gate closed
    ang = np.linspace(0, 2 * np.pi, 200, endpoint=False)
    r = motion_gate(prev, prev + np.stack([np.cos(ang), np.sin(ang)], 1))
    assert not r.gate and r.sigma_theta > 3


def test_weighting_magnitude_favours_large_coherent_flow():
    rng = np.random.default_rng(1)
    prev = rng.uniform(0, 300, (300, 2))
    flow = np.zeros((300, 2))
    flow[:150] = [5.0, 0.0]  # camera-like coherent flow
    ang = rng.uniform(0, 2 * np.pi, 150)
    flow[150:] = 0.2 * np.stack([np.cos(ang), np.sin(ang)], 1)  # small tissue jitter
    u = motion_gate(prev, prev + flow, tau=PAPER_TAU)
    m = motion_gate(prev, prev + flow, tau=PAPER_TAU, weighting="magnitude")
    assert not u.gate and m.gate
    assert m.sigma_theta < u.sigma_theta and m.sigma_theta_uniform == pytest.approx(u.sigma_theta)


def test_no_flow_means_static():
    rng = np.random.default_rng(2)
    prev = rng.uniform(0, 300, (100, 2))
    cur = prev + rng.normal(scale=0.01, size=prev.shape) + [0.02, 0.0]  # coherent but sub-noise
    r = motion_gate(prev, cur, min_flow_px=0.1)
    assert not r.gate and r.reason == "no_flow" and np.isnan(r.sigma_theta)
    assert r.median_flow_px < 0.1
    r = motion_gate(prev, prev.copy())  # exactly zero flow: no direction at all
    assert not r.gate and r.reason == "no_flow"


def test_too_few_tracks_close_the_gate():
    prev = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 5.0]])
    r = motion_gate(prev, prev + [2.0, 0.0], min_tracks=10)
    assert not r.gate and r.reason == "too_few_tracks" and r.n_tracks == 3
    r = motion_gate(np.zeros((0, 2)), np.zeros((0, 2)))
    assert not r.gate and r.reason == "too_few_tracks" and np.isnan(r.median_flow_px)
    r = motion_gate(prev, prev + 1.0, weights=np.zeros(3), weighting="confidence", min_tracks=2)
    assert not r.gate and r.reason == "too_few_tracks"


@pytest.mark.parametrize("kwargs, fragment", [
    ({"prev": np.zeros((5, 3)), "cur": np.zeros((5, 3))}, "shape"),
    ({"prev": np.zeros((5, 2)), "cur": np.zeros((4, 2))}, "shape"),
    ({"prev": np.full((5, 2), np.nan), "cur": np.zeros((5, 2))}, "finite"),
    ({"prev": np.zeros((5, 2)), "cur": np.zeros((5, 2)), "weights": -np.ones(5)}, "weights"),
    ({"prev": np.zeros((5, 2)), "cur": np.zeros((5, 2)), "weighting": "median"}, "weighting"),
    ({"prev": np.zeros((5, 2)), "cur": np.zeros((5, 2)), "tau": 0.0}, "tau"),
])
def test_bad_input_raises(kwargs, fragment):
    with pytest.raises(InputError, match=fragment):
        motion_gate(**kwargs)


def test_circular_std_and_row():
    assert circular_std([0.0, np.pi])[0] > 8  # R = 0 up to rounding
    assert circular_std([0.0, np.pi / 2, np.pi, 3 * np.pi / 2])[0] > 8
    with pytest.raises(InputError):
        circular_std([])
    prev = np.random.default_rng(3).uniform(0, 100, (20, 2))
    row = motion_gate(prev, prev + [1.0, 0.0], frame=1).row()  # a gate.csv row (written by t2m.io.gate)
    assert list(row)[:4] == ["frame", "sigma_theta", "gate", "median_flow_px"]  # the columns gate.csv keeps first
    assert (row["frame"], row["sigma_theta"], row["gate"]) == (1, 0.0, 1)
    assert row["median_flow_px"] == pytest.approx(1.0)


def gate_series(seq, **kwargs):
    tracker = LKTracker()
    out = []
    for t in range(len(seq.images)):
        c = tracker.step(t, seq.images[t], seq.masks[t])
        if t:
            out.append(motion_gate(c.prev, c.cur, c.confidence, frame=t, **kwargs))
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_gate_classifies_synthetic_frames(sequences, seed):
    seq = sequences(seed)
    gt = seq.moving[1:]
    res = gate_series(seq, tau=SYNTH_TAU, weighting="magnitude")
    ok = np.array([r.gate == m for r, m in zip(res, gt)])
    # camera-induced image motion per frame: GT points of t-1 seen from camera t
    cam_flow = np.zeros(len(gt))
    for t in range(1, len(seq.images)):
        g0 = seq.tracks[t - 1]
        T_c_w = np.linalg.inv(seq.poses[t])
        P = g0["points_3d"] @ T_c_w[:3, :3].T + T_c_w[:3, 3]
        uv = P[:, :2] / P[:, 2:] * seq.K[0, 0] + seq.K[:2, 2]
        cam_flow[t - 1] = np.median(np.linalg.norm(uv - g0["points"], axis=1)[g0["visible"]])
    detectable = ~gt | (cam_flow >= 0.5)  # the last frame of a moving ramp moves the camera 0.1-0.2 px
    assert ok[detectable].mean() >= MIN_ACCURACY, ok[detectable].mean()
    assert ok.mean() >= 0.93, ok.mean()  # all frames, the sub-pixel ramp ends included
    # the paper's τ never opens the gate on a static frame (the safe side) ...
    sig = np.array([r.sigma_theta for r in res])
    static = ~gt
    assert (np.nan_to_num(sig[static], nan=np.inf) > PAPER_TAU).all()
    # ... and static frames are far from the moving bulk
    assert np.nanmin(sig[static]) > 1.1
