"""Relocalisation: a frame whose tracks all died gets its pose from SIFT matches against recent frames."""

from __future__ import annotations

import logging

import numpy as np

from t2m.config import load_config
from t2m.frontend.odometry import StereoOdometry, held_summary


def _run(seq, frames, lose_at=None, **cfg_overrides):
    cfg = load_config(None, [f"{k}={v}" for k, v in cfg_overrides.items()])
    odo = StereoOdometry(seq.K, cfg)
    for t in frames:
        if t == lose_at:
            odo.tracker.reset()  # every track dies: nothing to pair frame t with
        odo.step(t, seq.images[t], seq.depths[t], seq.masks[t])
    return odo


def _relative_error(odo, seq, t, s=0):
    """Translation error (m) of frame t's pose relative to frame s, against ground truth."""
    est = np.linalg.inv(odo.graph.estimate(s)) @ odo.graph.estimate(t)
    gt = np.linalg.inv(seq.poses[s]) @ seq.poses[t]
    return float(np.linalg.norm(est[:3, 3] - gt[:3, 3]))


def test_relocalisation_recovers_the_pose_after_every_track_is_lost(sequences):
    seq = sequences(0, 14, "moving")
    frames = range(14)
    odo = _run(seq, frames, lose_at=8)
    r = {x.index: x for x in odo.results}
    assert r[8].status == "relocalised"
    # the tracks left after each stage, never more after a later one
    counts = [r[5].survival[k] for k in ("tracked", "lk", "forward_backward", "photometric", "mask", "pairs",
                                         "lifted", "inliers")]
    assert counts == sorted(counts, reverse=True) and counts[-1] > 0
    assert "lk" not in r[8].survival  # nothing was tracked into frame 8
    assert all(r[t].status == "moving" for t in frames if t not in (0, 8))  # tracking resumes from the re-seeds
    travel = np.linalg.norm(seq.poses[8][:3, 3] - seq.poses[0][:3, 3])
    assert travel > 3e-3  # the camera really moved by then
    ref = _run(seq, frames)  # the same frames with the tracks intact
    for t in (8, 13):
        assert _relative_error(odo, seq, t) < max(3e-4, 2 * _relative_error(ref, seq, t))
    # switched off, the same frame is held at the previous pose and the motion since then is lost
    off = _run(seq, frames, lose_at=8, **{"odometry.relocalise": "false"})
    assert {x.index: x for x in off.results}[8].status == "held_no_tracks"
    step = np.linalg.norm(seq.poses[8][:3, 3] - seq.poses[7][:3, 3])
    assert _relative_error(off, seq, 8, 7) > 0.9 * step  # the frame's motion missing
    assert _relative_error(odo, seq, 8, 7) < 0.2 * step


def test_a_sequence_without_texture_is_lost_and_says_so(caplog, tmp_path):
    K = np.array([[200.0, 0, 79.5], [0, 200.0, 63.5], [0, 0, 1]])
    odo = StereoOdometry(K, load_config())
    flat = np.full((128, 160, 3), 0.5, np.float32)
    depth = np.full((128, 160), 0.06, np.float32)
    with caplog.at_level(logging.WARNING):
        for t in range(6):
            odo.step(t, flat, depth)
    assert [r.status for r in odo.results[1:]] == ["lost"] * 5
    counts, warning = held_summary(odo.results)
    assert counts == {"lost": 5} and warning is not None and "5 of 6 frames" in warning
    assert "lost" in caplog.text
    # gate.csv says where each pose came from, and t2m eval's table warns
    from t2m.eval.evaluate import _sources_lines, pose_sources
    from t2m.io.gate import write_gate_csv

    write_gate_csv(tmp_path / "gate.csv", [r.gate for r in odo.results if r.gate is not None])
    sources = pose_sources(tmp_path)
    assert sources == {"lost": 5}
    lines = _sources_lines(sources)
    assert lines[0] == "pose sources  lost 5" and "5 of 5 frames held or lost" in lines[1]


def test_a_frame_from_elsewhere_is_lost_not_mapped_and_tracking_resumes(tmp_path):
    import json
    import shutil

    from t2m.cli.main import main
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    seq, other = tmp_path / "seq", tmp_path / "other"
    for out, seed in ((seq, 0), (other, 7)):
        write_sequence(SynthConfig(frames=8, width=160, height=128, deform="none", motion="moving", seed=seed,
                                   pngs=True), out, progress=False)
    for side in "lr":  # frame 4 shows another scene: nothing in it is shared with the sequence or its map
        shutil.copy(other / "video_frames" / f"000004{side}.png", seq / "video_frames" / f"000004{side}.png")
    ws = tmp_path / "ws"
    assert main(["run", str(seq), "--out", str(ws), "-q", "--set", "mapping.iterations=10"]) == 0
    m = json.loads((ws / "metrics.json").read_text())
    status = [f["status"] for f in m["frames"]]
    assert status[4] == "lost/lost, not mapped"
    assert status[5] == "relocalised/mapped" and all(s.endswith("/mapped") for s in status[6:])
    assert m["summary"]["held"] == {"lost": 1}
