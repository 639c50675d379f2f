"""Async mapping (``run.mapping_mode: async``): the worker's queue, late poses, complete outputs, clean stops.

Async runs are not deterministic (which frames the mapper takes depends on timing), so the
end-to-end tests check invariants: every frame has a pose, a render and a finite PSNR, in
order; the trajectory stays within a bound of the synchronous run's; errors and Ctrl-C stop
the worker. The synchronous loop's bitwise reproducibility is tests/test_pipeline.py's.
"""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.errors import ConfigError, InputError
from t2m.geometry.se3 import se3_exp
from t2m.io.sources import open_sequence
from t2m.io.trajectory import read_tum
from t2m.pipeline import Pipeline
from t2m.pipeline_async import MapJob, MappingWorker
from t2m.synthetic import write_sequence

SYNTH_CONFIG = DEFAULT_CONFIG.parent / "synthetic.yaml"
FAST = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
        "run.checkpoint_every=4", "mapping.max_gaussians=3000"]
N = 10


def _cfg(*extra: str):
    return load_config(SYNTH_CONFIG, FAST + list(extra))


def _worker_threads() -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == "t2m-mapper" and t.is_alive()]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("async") / "seq"
    write_sequence(SynthConfig(frames=N, width=160, height=128, seed=1, deform="tool", motion="intermittent",
                               segment_frames=4, pngs=True), out, progress=False)
    return out


# --------------------------------------------------------------------------- the worker alone


class FakeStage:
    """A MappingStage stand-in: records the poses it is given; ``gate`` holds a job until set."""

    def __init__(self, fail_at: int | None = None):
        self.mapper = SimpleNamespace(gaussians=[0] * 7)
        self.gate = threading.Event()
        self.gate.set()
        self.calls: list[tuple[str, int, np.ndarray]] = []
        self.fail_at = fail_at

    def process(self, t, frame, depth, T_w_c_init, gate_open, corr):
        self.gate.wait(10)
        if t == self.fail_at:
            raise InputError(f"frame {t}: broken on purpose")
        self.calls.append(("map", t, T_w_c_init))
        T = se3_exp(np.r_[0.001 * (t + 1), 0, 0, 0, 0, 0]) @ T_w_c_init  # a "refinement" of 1 mm per frame
        return SimpleNamespace(status="mapped", psnr=30.0 + t, n_gaussians=7, T_w_c=T, pose_optimised=True,
                               iterations=5)

    def render_only(self, t, frame, T_w_c):
        self.calls.append(("render", t, T_w_c))
        return 20.0 + t


def _job(t: int, key: bool, T: np.ndarray, ref: int | None = None, T_ref: np.ndarray | None = None) -> MapJob:
    return MapJob(t, None, np.zeros((2, 2)) if key else None, T, ref, T_ref, False)


def _wait_for(cond, timeout: float = 10.0) -> None:
    t0 = time.perf_counter()
    while not cond():
        assert time.perf_counter() - t0 < timeout, "timed out"
        time.sleep(0.005)


def test_worker_queue_bounds_order_and_the_late_pose_bridge():
    stage = FakeStage()
    stage.gate.clear()  # the mapper is "busy" with the first job until released
    w = MappingWorker(stage, max_keyframes=1, max_lag=3)
    try:
        T_fe = [se3_exp(np.r_[0.0, 0.002 * t, 0, 0, 0.01 * t, 0]) for t in range(5)]
        w.submit(_job(0, True, T_fe[0]))
        _wait_for(lambda: w._busy)  # taken: no keyframe waits
        assert w.keyframe_room()
        w.submit(_job(1, True, T_fe[1], 0, T_fe[0]))
        assert not w.keyframe_room()  # one keyframe waits: a due keyframe would be rendered only (skip)
        w.submit(_job(2, False, T_fe[2], 1, T_fe[1]))
        w.submit(_job(3, False, T_fe[3], 1, T_fe[1]))
        # three jobs wait = max_lag: the next submit waits for the worker
        done = threading.Event()
        threading.Thread(target=lambda: (w.submit(_job(4, False, T_fe[4], 1, T_fe[1])), done.set())).start()
        time.sleep(0.2)
        assert not done.is_set()
        stage.gate.set()
        assert done.wait(10)
        w.drain()
        out = w.results()
    finally:
        w.close()
    assert [o.t for o in out] == [0, 1, 2, 3, 4]
    assert [o.keyframe for o in out] == [True, True, False, False, False]
    assert [o.psnr for o in out] == [30.0, 31.0, 22.0, 23.0, 24.0]
    # frame 1 starts from frame 0's refined pose times the front end's motion 0 -> 1; frames 2-4 from frame 1's
    T0_ref = out[0].T_w_c
    np.testing.assert_allclose(stage.calls[1][2], T0_ref @ np.linalg.inv(T_fe[0]) @ T_fe[1], atol=1e-12)
    for k, t in ((2, 2), (3, 3), (4, 4)):
        np.testing.assert_allclose(stage.calls[k][2], out[1].T_w_c @ np.linalg.inv(T_fe[1]) @ T_fe[t], atol=1e-12)
    assert not _worker_threads()


def test_a_worker_error_is_raised_in_the_main_thread_and_stops_the_worker():
    stage = FakeStage(fail_at=1)
    w = MappingWorker(stage, max_keyframes=1, max_lag=4)
    try:
        w.submit(_job(0, True, np.eye(4)))
        w.submit(_job(1, True, np.eye(4), 0, np.eye(4)))
        with pytest.raises(InputError, match="broken on purpose"):
            w.drain()
            w.results()
        _wait_for(lambda: not _worker_threads())
    finally:
        w.close()


# --------------------------------------------------------------------------- end to end


@pytest.fixture(scope="module")
def sync_run(sequence, tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("ws") / "sync"
    Pipeline(sequence, ws, _cfg()).run()
    return ws


def _ate_mm(ws: Path, sequence: Path) -> float:
    from t2m.eval.trajectory_metrics import trajectory_errors

    with open_sequence(sequence) as src:
        gt = src.poses
    _, T = read_tum(ws / "trajectory.tum")
    return trajectory_errors(T, gt).as_dict()["ate_rmse_mm"]


@pytest.mark.parametrize("full", ["skip_static", "skip", "wait"])
def test_async_run_outputs_are_complete_and_in_order(sequence, sync_run, tmp_path, full):
    ws = tmp_path / "ws"
    seen = []
    # skip: also without a checkpoint during the run (the first metrics.json is written in the final block)
    every = ["run.checkpoint_every=0"] if full == "skip" else []
    summary = Pipeline(sequence, ws, _cfg("run.mapping_mode=async", f"run.async_full={full}", "run.async_max_lag=3",
                                          *every)).run(on_frame=lambda r: seen.append(r.frame))
    assert seen == list(range(N))  # on_frame in frame order, once each
    ts, _ = read_tum(ws / "trajectory.tum")
    assert np.array_equal(ts, np.arange(N))
    assert sorted(int(p.stem) for p in (ws / "renders").glob("*.png")) == list(range(N))
    m = json.loads((ws / "metrics.json").read_text())
    frames = m["frames"]
    assert [f["frame"] for f in frames] == list(range(N))
    assert all(np.isfinite(f["psnr"]) for f in frames)
    assert frames[0]["status"] == "first/first"
    mapped = [f["frame"] for f in frames if not f["status"].endswith("/rendered")]
    assert summary["async"]["keyframes"] == len(mapped) >= 1
    if full == "wait":
        assert mapped == list(range(N)) and summary["async"]["skipped"] == 0  # every due keyframe waits its turn
    if full == "skip_static":  # a frame where the camera moved is always mapped (new surface at its borders)
        assert not [f for f in frames if f["status"].startswith("moving/") and f["status"].endswith("/rendered")]
        assert any(f["status"].startswith("moving/") for f in frames)
    assert summary["psnr_mean"] > 20
    # the final checkpoint (t2m export reads it) and the exports
    assert (ws / "checkpoint" / "state.pt").is_file() and (ws / "gaussians.ply").is_file()
    assert "exports" in m
    assert _ate_mm(ws, sequence) < 2.0 * _ate_mm(sync_run, sequence) + 0.1
    assert not _worker_threads()


def test_async_ctrl_c_stops_the_worker_and_leaves_whole_files(sequence, tmp_path):
    ws = tmp_path / "ws"

    def stop(rec):
        if rec.frame == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Pipeline(sequence, ws, _cfg("run.mapping_mode=async")).run(on_frame=stop)
    _wait_for(lambda: not _worker_threads())
    assert not (ws / ".t2m.lock").exists()
    assert not list(ws.rglob("*.tmp*"))
    # not resumable: --resume is refused with the mode named; --overwrite starts afresh
    with pytest.raises(ConfigError, match="mapping_mode=async is not resumable"):
        Pipeline(sequence, ws, _cfg("run.mapping_mode=async"), resume=True).run()


def test_async_worker_error_is_the_usual_one_line_error(sequence, tmp_path, capsys, monkeypatch):
    from t2m import pipeline

    real = pipeline.MappingStage.process

    def broken(self, t, *a, **kw):
        if t == 3:
            raise InputError(f"frame {t}: the mapper broke")
        return real(self, t, *a, **kw)

    monkeypatch.setattr(pipeline.MappingStage, "process", broken)
    args = ["run", str(sequence), "--out", str(tmp_path / "ws"), "--mapping-mode", "async", "-q",
            "--set", "run.async_full=wait"] + sum((["--set", s] for s in FAST), [])
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["t2m: error: frame 3: the mapper broke"]
    _wait_for(lambda: not _worker_threads())


def test_cli_refuses_rerun_with_async(sequence, tmp_path, capsys):
    assert main(["run", str(sequence), "--out", str(tmp_path / "ws"), "--mapping-mode", "async",
                 "--rerun", str(tmp_path / "x.rrd"), "-q"]) == 2
    err = capsys.readouterr().err
    assert "--rerun needs run.mapping_mode=sync" in err and not (tmp_path / "ws").exists()


def test_mapping_mode_is_validated():
    with pytest.raises(ConfigError, match="run.mapping_mode"):
        load_config(None, ["run.mapping_mode=sometimes"])
    with pytest.raises(ConfigError, match="run.async_queue"):
        load_config(None, ["run.async_queue=0"])


# --------------------------------------------------------------------------- item 5: the budget by image size


def test_mapping_budget_and_strides_scale_with_the_image():
    from t2m.config import scale_mapping_to_size

    cfg = load_config(None)
    assert scale_mapping_to_size(cfg, 320, 256) is cfg and scale_mapping_to_size(cfg, 160, 128) is cfg
    big = scale_mapping_to_size(cfg, 640, 512)  # r = 4, exponent 0.5: budget x 2, strides x sqrt(2), rounded
    assert (big.mapping.max_gaussians, big.mapping.seed_stride, big.mapping.add_stride) == (80000, 4, 4)
    assert (cfg.mapping.max_gaussians, cfg.mapping.seed_stride) == (40000, 3)  # the run's own config untouched
    dense = scale_mapping_to_size(load_config(None, ["run.budget_exponent=1"]), 640, 512)
    assert (dense.mapping.max_gaussians, dense.mapping.seed_stride) == (160000, 3)
    same = scale_mapping_to_size(load_config(None, ["run.budget_exponent=0"]), 640, 512)
    assert (same.mapping.max_gaussians, same.mapping.seed_stride) == (40000, 6)
    fixed = load_config(None, ["run.mapping_scaling=fixed"])
    assert scale_mapping_to_size(fixed, 640, 512) is fixed
    with pytest.raises(ConfigError, match="run.budget_exponent"):
        load_config(None, ["run.budget_exponent=1.5"])
