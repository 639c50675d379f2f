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


# ---------------------------------------------------------------- the rigid gate (default mode)

def _rigid_scene(f: float = 200.0, n: int = 80, seed: int = 0):
    """Points 5-7 cm ahead of a pinhole camera (K with focal f, 320x256 at f = 200)."""
    rng = np.random.default_rng(seed)
    K = np.array([[f, 0, 1.6 * f / 2], [0, f, 1.28 * f / 2], [0, 0, 1]])
    P = np.c_[rng.uniform(-0.025, 0.025, (n, 2)), rng.uniform(0.05, 0.07, n)]
    return K, P


def _pixels(P, K):
    return P[:, :2] / P[:, 2:] @ K[:2, :2].T + K[:2, 2]


def _observe(K, P_cur, move=(0.0, 0.0, 0.0), tissue=None, noise_px=0.03, seed=1):
    """Tracks of the points P_cur of frame t seen from frame t-1 shifted by ``move`` (m), plus tissue motion."""
    rng = np.random.default_rng(seed)
    P_prev = P_cur + np.asarray(move)  # camera translation: the points move the other way in its frame
    if tissue is not None:
        P_prev = P_prev - tissue
    prev = _pixels(P_prev, K) + rng.normal(0, noise_px, (len(P_cur), 2))
    cur = _pixels(P_cur, K) + rng.normal(0, noise_px, (len(P_cur), 2))
    return prev, cur, P_prev, P_cur


def _rigid(prev, cur, P_prev, P_cur, K, **gate):
    from t2m.config import Config
    from t2m.frontend.gate import MotionGate

    cfg = Config()
    for k, v in gate.items():
        setattr(cfg.gate, k, v)
    return MotionGate(cfg.gate, cfg.align, K).decide(prev, cur, None, P_prev, P_cur, frame=1)


def test_rigid_gate_opens_on_camera_motion_and_rests_on_noise():
    K, P = _rigid_scene()
    r = _rigid(*_observe(K, P, move=(0.0006, 0, 0)), K)  # 0.6 mm sideways: ~2 px
    assert r.gate and r.reason == "moving" and r.mode == "rigid"
    assert r.rigid_flow_px == pytest.approx(0.0006 / 0.06 * 200, rel=0.2)
    assert r.residual_flow_px < 0.1 and r.motion_chi2 > 100
    forward = _rigid(*_observe(K, P, move=(0, 0, 0.0008)), K)  # along the view axis: radial flow
    assert forward.gate
    still = _rigid(*_observe(K, P, noise_px=0.15), K)  # tracking noise alone, median flow above min_flow_px
    assert still.median_flow_px > 0.1 and not still.gate
    assert still.reason in ("insignificant", "slow")


def test_rigid_gate_rests_while_tissue_moves_in_bulk():
    """Breathing-like: the surface moves ~0.12 mm towards the camera, tilted (a significant, slow 'motion')."""
    K, P = _rigid_scene()
    bulk = np.tile([0.00003, 0.0, -0.00012], (len(P), 1)) * np.linspace(0.8, 1.0, len(P))[:, None]
    r = _rigid(*_observe(K, P, tissue=bulk, noise_px=0.01), K)
    assert r.motion_chi2 > 22.46  # significant against identity ...
    assert r.median_flow_px > 0.1  # not "no flow" ...
    assert not r.gate and r.reason == "slow"  # ... but far below a camera's motion


def test_rigid_gate_threshold_is_an_angle():
    """The same motion gives the same decision at twice the resolution (focal length)."""
    for move, want in ((0.0006, True), (0.00004, False)):
        got = []
        for f in (200.0, 400.0):
            K, P = _rigid_scene(f=f)
            got.append(_rigid(*_observe(K, P, move=(move, 0, 0), noise_px=0.01), K))
        assert [r.gate for r in got] == [want, want]
        assert got[1].threshold_px == pytest.approx(2 * got[0].threshold_px)


def test_rigid_gate_hysteresis_lasts_one_frame():
    from t2m.config import Config
    from t2m.frontend.gate import MotionGate

    K, P = _rigid_scene()
    cfg = Config()
    gate = MotionGate(cfg.gate, cfg.align, K)
    slow = 0.06 * 0.0009  # 0.9 mrad: between hysteresis * open_angle and open_angle
    seq = [0.0006, slow, slow, slow]

    def step(move, k):
        prev, cur, P_prev, P_cur = _observe(K, P, move=(move, 0, 0), noise_px=0.01, seed=k)
        return gate.decide(prev, cur, None, P_prev, P_cur, frame=k)

    out = [step(m, k) for k, m in enumerate(seq)]
    assert [r.gate for r in out] == [True, True, False, False]
    assert out[1].threshold_px == pytest.approx(cfg.gate.hysteresis * out[0].threshold_px)
    gate.reset()
    assert not step(slow, 9).gate


def test_rigid_gate_without_depth_uses_the_2d_flow():
    K, P = _rigid_scene()
    prev, cur, P_prev, P_cur = _observe(K, P, move=(0.0006, 0, 0))
    r = _rigid(prev, cur, None, None, K)
    assert r.gate and r.reason == "moving_2d" and np.isnan(r.motion_chi2)
    nan = np.full_like(P_prev, np.nan)  # depth invalid everywhere
    assert _rigid(prev, cur, nan, nan, K).reason == "moving_2d"
    assert not _rigid(prev, prev + 0.01, None, None, K).gate  # below min_flow_px


def test_sigma_theta_mode_is_eq1_unchanged():
    from t2m.config import Config
    from t2m.frontend.gate import MotionGate

    cfg = Config()
    cfg.gate.mode = "sigma_theta"
    rng = np.random.default_rng(4)
    prev = rng.uniform(0, 300, (50, 2))
    cur = prev + [1.5, 0.3] + rng.normal(0, 0.4, (50, 2))
    got = MotionGate(cfg.gate, cfg.align, np.eye(3)).decide(prev, cur, None, frame=2)
    want = motion_gate(prev, cur, tau=cfg.gate.tau, weighting=cfg.gate.weighting, frame=2)
    assert got == want


@pytest.mark.parametrize("key,value", [("mode", "magic"), ("open_angle", 0.0), ("hysteresis", 1.5),
                                       ("significance", -1.0), ("min_tracks", 0)])
def test_gate_config_is_validated(key, value):
    from t2m.config import Config
    from t2m.errors import ConfigError

    cfg = Config()
    setattr(cfg.gate, key, value)
    with pytest.raises(ConfigError, match="gate"):
        cfg.validate()


@pytest.mark.parametrize("seed", SEEDS)
def test_default_gate_classifies_synthetic_frames(sequences, seed):
    """The default (rigid) gate on the intermittent tool scene, lifted with its depth: no static frame opened."""
    from t2m.config import Config
    from t2m.frontend.gate import MotionGate
    from t2m.geometry.align import lift_correspondences

    seq = sequences(seed)
    cfg = Config()
    gate = MotionGate(cfg.gate, cfg.align, seq.K)
    tracker = LKTracker()
    res = []
    for t in range(len(seq.images)):
        c = tracker.step(t, seq.images[t], seq.masks[t])
        if t:
            P0, P1, _, _ = lift_correspondences(c.prev, c.cur, seq.depths[t - 1], seq.depths[t], seq.K)
            res.append(gate.decide(c.prev, c.cur, c.confidence, P0, P1, frame=t))
    gt = seq.moving[1:]
    got = np.array([r.gate for r in res])
    assert not (got & ~gt).any()  # the safe side: a static frame is never opened
    assert (got == gt).mean() >= 0.93


def test_default_gate_on_real_in_vivo_frames():
    """Hamlyn in-vivo frames (tests/data/hamlyn6_small, PROVENANCE.md): a moving pair opens, a resting one stays closed.

    Eq. 1 at the paper's τ would close the moving pair (its forward motion spreads the directions).
    """
    from pathlib import Path

    from t2m.chain import FrontEnd
    from t2m.config import Config
    from t2m.frontend.gate import MotionGate
    from t2m.geometry.align import lift_correspondences

    cfg = Config()
    res, prev_depth = [], None
    with FrontEnd.open(Path(__file__).parents[1] / "data" / "hamlyn6_small", cfg) as fe:
        gate = MotionGate(cfg.gate, cfg.align, fe.K)
        for t in range(len(fe)):
            frame = fe.frame(t)
            depth = fe.depth(frame)
            c = fe.odometry.tracker.step(t, frame.left, frame.mask)
            if prev_depth is not None:
                P0, P1, _, _ = lift_correspondences(c.prev, c.cur, prev_depth, depth, fe.K, c.confidence)
                res.append(gate.decide(c.prev, c.cur, c.confidence, P0, P1, frame=t))
            prev_depth = depth
    assert res[0].gate and res[0].reason == "moving" and res[0].sigma_theta > PAPER_TAU
    # the 16 s jump: tracking lost, or (LK on local contrast, issue 17) a few tracks without depth in both
    # frames, gated on their 2D flow; either way no rigid motion to continue into the next pair
    assert res[1].reason in ("too_few_tracks", "moving_2d") and res[1].n_tracks < 40
    assert not res[2].gate  # the resting pair after the jump: no hysteresis from a 2D-only decision
    assert res[2].reason == "slow" and res[2].motion_chi2 > cfg.gate.significance  # tissue motion: significant, slow
