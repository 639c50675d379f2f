"""The online front end end to end: SGBM depth, LK tracks, gate, robust alignment, pose graph.

One 40-frame intermittent `tool` sequence (320x256) is written once and run
through `t2m odometry` with and without the gate; the analytic ground truth
tells how far the trajectory is off and whether it moved while the camera rested.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.eval.trajectory_metrics import trajectory_errors
from t2m.frontend.odometry import StereoOdometry
from t2m.io.sources import open_sequence
from t2m.io.tracks import read_tracks
from t2m.io.trajectory import read_tum
from t2m.synthetic import write_sequence

SYNTH_CONFIG = DEFAULT_CONFIG.parent / "synthetic.yaml"
ATE_MAX = 0.6e-3  # m; measured 0.42-0.48 mm on 60-frame scenes (docs/frontend-motion.md)
STATIC_DRIFT_MAX = 1e-9  # m between consecutive frames of a static segment


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("odo") / "seq"
    write_sequence(SynthConfig(frames=40, seed=2, deform="tool", motion="intermittent", pngs=True), out,
                   progress=False)
    return out


@pytest.fixture(scope="module")
def runs(sequence, tmp_path_factory):
    """Workspaces of `t2m odometry` with and without the gate."""
    root = tmp_path_factory.mktemp("ws")
    out = {}
    for name, extra in (("gate", []), ("nogate", ["--no-gate"])):
        ws = root / name
        assert main(["odometry", str(sequence), "--out", str(ws), "--config", str(SYNTH_CONFIG), "-q", *extra]) == 0
        out[name] = ws
    return out


def _moving(poses: np.ndarray) -> np.ndarray:
    return np.r_[False, np.any(poses[1:] != poses[:-1], axis=(1, 2))]


def test_workspace_files(runs):
    ws = runs["gate"]
    for name in ("odometry.tum", "gate.csv", "tracks.npz", "posegraph.g2o", "rectification.json", "config.yaml"):
        assert (ws / name).is_file(), name
    assert len(list((ws / "depth").glob("*.npy"))) == 40
    data = read_tracks(ws / "tracks.npz")
    assert set(np.unique(data["obs_frame"])) == set(range(40))
    lifted = np.isfinite(data["obs_P_c"]).all(1)
    assert lifted.mean() > 0.8  # most observations lie on valid depth
    assert np.all((data["obs_P_c"][lifted, 2] > 0.03) & (data["obs_P_c"][lifted, 2] < 0.2))


def test_gated_odometry_is_accurate_and_still_when_the_camera_rests(runs, sequence):
    with open_sequence(sequence) as src:
        gt = src.poses
    ts, T = read_tum(runs["gate"] / "odometry.tum")
    assert np.array_equal(ts, np.arange(40))
    err = trajectory_errors(T, gt)
    assert err.ate_rmse < ATE_MAX, f"ATE {err.ate_rmse * 1e3:.3f} mm"
    moving = _moving(gt)
    steps = np.linalg.norm(T[1:, :3, 3] - T[:-1, :3, 3], axis=1)
    # the static-camera factor freezes the pose in every truly static frame the gate caught
    gate = np.loadtxt(runs["gate"] / "gate.csv", delimiter=",", skiprows=1)
    closed = gate[:, 2] == 0
    assert np.all(steps[closed] < STATIC_DRIFT_MAX)
    assert (closed == ~moving[1:]).mean() >= 0.9


def test_without_the_gate_tissue_motion_leaks_into_the_trajectory(runs, sequence):
    with open_sequence(sequence) as src:
        gt = src.poses
    moving = _moving(gt)
    _, T_gate = read_tum(runs["gate"] / "odometry.tum")
    _, T_free = read_tum(runs["nogate"] / "odometry.tum")
    static_steps = lambda T: np.linalg.norm(T[1:, :3, 3] - T[:-1, :3, 3], axis=1)[~moving[1:]]  # noqa: E731
    assert static_steps(T_free).sum() > 1e-3  # > 1 mm of spurious motion while the camera rests
    assert static_steps(T_gate).sum() < 0.1 * static_steps(T_free).sum()
    assert trajectory_errors(T_gate, gt).ate_rmse < trajectory_errors(T_free, gt).ate_rmse


def test_pose_priors_are_fused(sequence, runs, tmp_path):
    """A clean prior pulls the trajectory towards the truth; a heavily noisy one is smoothed by the odometry."""
    from t2m.geometry.se3 import se3_exp

    with open_sequence(sequence) as src:
        gt = src.poses
    rng = np.random.default_rng(5)
    noisy = [gt[0]]
    for T in gt[1:]:  # ~6 mm, ~1 degree per frame (the "heavy" level)
        axis = rng.normal(size=3)
        noisy.append(se3_exp(np.r_[rng.uniform(-0.012, 0.012, 3), axis / np.linalg.norm(axis) * 0.018]) @ T)
    noisy = np.stack(noisy)
    from t2m.io.trajectory import write_tum

    write_tum(tmp_path / "noisy.txt", noisy)
    _, T_none = read_tum(runs["gate"] / "odometry.tum")
    ate = {}
    for name, prior in (("clean", sequence / "groundtruth.txt"), ("noisy", tmp_path / "noisy.txt")):
        ws = tmp_path / name
        assert main(["odometry", str(sequence), "--out", str(ws), "--prior", str(prior),
                     "--config", str(SYNTH_CONFIG), "-q", "--no-depth-files"]) == 0
        _, T = read_tum(ws / "odometry.tum")
        ate[name] = trajectory_errors(T, gt, align=False).ate_rmse
    assert ate["clean"] < trajectory_errors(T_none, gt, align=False).ate_rmse
    assert ate["noisy"] < 0.2 * trajectory_errors(noisy, gt, align=False).ate_rmse


def test_graph_report(runs, capsys):
    assert main(["graph", str(runs["gate"])]) == 0
    out = capsys.readouterr().out
    assert "static" in out and "odometry" in out and "anchor" in out
    png = runs["gate"] / "posegraph.png"
    assert png.is_file() and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_stage_by_stage_gate_matches_the_online_gate(runs, capsys):
    ws = runs["gate"]
    online = (ws / "gate.csv").read_text()
    assert main(["gate", str(ws)]) == 0  # recomputed from tracks.npz, same config
    again = (ws / "gate.csv").read_text()
    cols = lambda text: [line.split(",")[:3] for line in text.splitlines()]  # noqa: E731
    assert cols(again) == cols(online)


def _odometry(K=None):
    cfg = load_config(SYNTH_CONFIG)
    return StereoOdometry(np.array([[200.0, 0, 79.5], [0, 200.0, 63.5], [0, 0, 1]]) if K is None else K, cfg)


def test_frames_without_depth_or_anything_to_see_hold_the_pose(caplog):
    rng = np.random.default_rng(0)
    img = rng.random((128, 160, 3)).astype(np.float32)
    depth = np.full((128, 160), 0.06, np.float32)
    odo = _odometry()
    odo.step(0, img, depth)
    r1 = odo.step(1, img, np.zeros_like(depth))
    assert r1.status == "held_no_depth" and "depth invalid everywhere" in caplog.text
    r2 = odo.step(2, img, depth, mask=np.zeros((128, 160), bool))  # the tool covers everything
    assert r2.status == "lost" and "no recent frame shares enough matches: lost" in caplog.text
    for r in (r1, r2):
        np.testing.assert_allclose(r.T_w_c, np.eye(4), atol=1e-9)


def test_bad_calls():
    odo = _odometry()
    img = np.zeros((128, 160, 3), np.float32)
    from t2m.errors import InputError

    with pytest.raises(InputError, match="depth must be"):
        odo.step(0, img, np.zeros((10, 10), np.float32))
    odo.step(0, img, np.zeros((128, 160), np.float32))
    with pytest.raises(InputError, match="indices must increase"):
        odo.step(0, img, np.zeros((128, 160), np.float32))
    with pytest.raises(InputError, match="K must be"):
        StereoOdometry(np.eye(2))


def test_stages_on_an_empty_workspace_name_the_missing_file(tmp_path, capsys):
    ws = tmp_path / "ws"
    ws.mkdir()
    assert main(["gate", str(ws)]) == 2
    assert "tracks.npz" in capsys.readouterr().err
    assert main(["track", str(ws)]) == 2
    err = capsys.readouterr().err
    assert "rectification.json" in err and "t2m rectify" in err
    assert main(["graph", str(ws)]) == 2
    assert "posegraph.g2o" in capsys.readouterr().err


def test_prior_with_wrong_columns_is_a_one_line_error(sequence, tmp_path, capsys):
    bad = tmp_path / "poses.txt"
    bad.write_text("0 0 0 0 0 0 0\n")
    assert main(["odometry", str(sequence), "--out", str(tmp_path / "ws"), "--prior", str(bad), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "poses.txt" in err[0]


def test_held_summary_warns_above_a_tenth():
    from types import SimpleNamespace

    from t2m.frontend.odometry import FrameStatus, held_summary

    def rs(*statuses):
        return [SimpleNamespace(status=s) for s in statuses]

    counts, warning = held_summary(rs(FrameStatus.FIRST, *[FrameStatus.MOVING] * 9, FrameStatus.HELD_DEGENERATE))
    assert counts == {"held_degenerate": 1} and warning is None  # 1 of 11: under a tenth
    counts, warning = held_summary(rs(FrameStatus.FIRST, FrameStatus.HELD_NO_TRACKS, FrameStatus.HELD_DEGENERATE,
                                      FrameStatus.STATIC))
    assert counts == {"held_no_tracks": 1, "held_degenerate": 1}
    assert warning is not None and "2 of 4 frames (50 %)" in warning and "too few tracks" in warning
    assert held_summary([]) == ({}, None)
