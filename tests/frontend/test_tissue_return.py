"""Camera or tissue: an excursion that returns is tissue motion (TissueReturn), end to end on a beating patch.

`t2m synth --deform heartbeat` slides a large patch of tissue 3 mm along the
surface and back every 14 frames; under a still camera the frame-to-frame rigid
gate takes it for camera motion (the patch holds most of the tracks). The
trajectory must stay at rest; with the camera moving, the gate must stay open.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import GateConfig, SynthConfig
from t2m.eval.trajectory_metrics import trajectory_errors
from t2m.frontend.gate import TissueReturn
from t2m.io.g2o import read_g2o
from t2m.io.gate import read_gate_table
from t2m.io.trajectory import read_tum
from t2m.synthetic import write_sequence

FRAMES = 36
WIDTH, HEIGHT = 256, 208


def _grid(n: int = 40) -> tuple[np.ndarray, np.ndarray]:
    ids = np.arange(n)
    uv = np.stack(np.meshgrid(np.linspace(20, 200, 8), np.linspace(20, 150, n // 8)), -1).reshape(-1, 2)
    return ids, uv


def _feed(ret: TissueReturn, shifts: list, moving: list[bool], nonrigid: float = 0.3) -> list[list[int]]:
    """Feed displacements from rest (dx, or (dx, dy)) of every track; what each update returned."""
    ids, uv = _grid()
    out = [ret.update(0, False, ids, uv, float("nan"))]
    for t, (d, mv) in enumerate(zip(shifts, moving), 1):
        cur = uv + (np.asarray(d, float) if np.ndim(d) else [d, 0.0])
        out.append(ret.update(t, mv, ids, cur, ret.measure(ids, cur), nonrigid))
    return out


def test_an_excursion_that_returns_is_tissue_and_sets_the_envelope():
    ret = TissueReturn(GateConfig(), focal=200.0)  # floor: 0.002 * 200 = 0.4 px
    beat = [2.0, 6.0, 10.0, 12.0, 9.0, 5.0, 3.0, 1.0]
    out = _feed(ret, beat, [True] * 7 + [False])
    returned = [frames for frames in out if frames]
    assert returned == [[1, 2, 3, 4, 5, 6, 7]]  # back at 3 px (frame 7) <= 0.35 x the 12 px peak: tissue
    assert ret.envelope_px == pytest.approx(1.5 * 12.0)
    assert ret.within_envelope(10.0) and not ret.within_envelope(20.0)


def test_a_camera_that_comes_back_is_not_tissue():
    beat = [2.0, 6.0, 10.0, 12.0, 9.0, 5.0, 3.0, 1.0]
    # the same out-and-back displacement, but rigid (residual / rigid flow 0.02): a camera moving and returning
    rigid = TissueReturn(GateConfig(), focal=200.0)
    assert not any(_feed(rigid, beat, [True] * 8, nonrigid=0.02)) and np.isnan(rigid.envelope_px)
    # a non-rigid one that goes round a loop back to the start: a camera circling back over breathing tissue
    loop = TissueReturn(GateConfig(), focal=200.0)
    angles = np.linspace(0.0, 2 * np.pi, 10)[1:]
    circle = [(6.0 * (1 - np.cos(a)), 6.0 * np.sin(a)) for a in angles]
    assert not any(_feed(loop, circle, [True] * len(circle))) and np.isnan(loop.envelope_px)
    # out and back along a line, non-rigid: tissue
    line = TissueReturn(GateConfig(), focal=200.0)
    assert any(_feed(line, [(x, 0.5 * x) for x in beat], [True] * 8))


def test_camera_motion_accumulates_and_is_kept():
    cfg = GateConfig(return_window=10)
    ret = TissueReturn(cfg, focal=200.0)
    out = _feed(ret, [2.0 * k for k in range(1, 16)], [True] * 15)
    assert not any(out) and np.isnan(ret.envelope_px)  # never came back: nothing re-labelled, nothing learned
    # switched off, and too few tracks alive since the rest frame: nothing measured either
    off = TissueReturn(GateConfig(return_window=0), focal=200.0)
    assert not any(_feed(off, [2.0, 8.0, 1.0], [True, True, False]))
    few = TissueReturn(GateConfig(return_min_tracks=100), focal=200.0)
    ids, uv = _grid()
    few.update(0, False, ids, uv, float("nan"))
    assert np.isnan(few.measure(ids, uv + 1.0))


@pytest.fixture(scope="module")
def beating(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("heartbeat")
    out = {}
    for motion in ("static", "moving"):
        seq = root / motion
        write_sequence(SynthConfig(frames=FRAMES, seed=1, deform="heartbeat", motion=motion, width=WIDTH,
                                   height=HEIGHT, pngs=True),
                       seq, progress=False)
        out[motion] = seq
    return out


def _odometry(seq: Path, ws: Path, *extra: str) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    assert main(["odometry", str(seq), "--out", str(ws), "-q", *extra]) == 0
    rows = read_gate_table(ws / "gate.csv")
    return read_tum(ws / "odometry.tum")[1], {k: np.array([r[k] for r in rows]) for k in rows[0]}


def test_beating_patch_under_a_still_camera_leaves_the_trajectory_at_rest(beating, tmp_path):
    poses, gate = _odometry(beating["static"], tmp_path / "ws")
    travel = np.linalg.norm(poses[:, :3, 3] - poses[0, :3, 3], axis=1).max()
    assert travel < 1e-5  # m
    assert gate["gate"].sum() == 0  # final decisions: every excursion returned
    assert gate["gate_online"].sum() > 0  # the first beat opened the gate as it happened ...
    assert np.nanmax(gate["envelope_px"]) > 0  # ... and taught the envelope
    kinds = {e[0] for e in read_g2o(tmp_path / "ws" / "posegraph.g2o").edges}
    assert "returned" in kinds
    # without the rule the beat goes into the trajectory (what the rule is for)
    poses0, gate0 = _odometry(beating["static"], tmp_path / "ws0", "--set", "gate.return_window=0")
    assert gate0["gate"].sum() > FRAMES // 2
    assert np.linalg.norm(poses0[:, :3, 3] - poses0[0, :3, 3], axis=1).max() > 1e-3


def test_beating_patch_under_a_moving_camera_keeps_the_gate_open(beating, tmp_path):
    poses, gate = _odometry(beating["moving"], tmp_path / "ws")
    assert gate["gate"].mean() > 0.9
    gt = read_tum(beating["moving"] / "groundtruth.txt")[1]
    ate = trajectory_errors(poses, gt).ate_rmse
    assert ate < 4e-3  # m: bounded, not yet at the 0.5 mm goal (the patch holds the consensus)
