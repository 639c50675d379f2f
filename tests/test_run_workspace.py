"""`t2m run` and its workspace (issue 16): fresh / --overwrite / --resume / lock, full disks, fingerprints."""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.errors import ConfigError, InputError
from t2m.io.trajectory import read_tum
from t2m.pipeline import CHECKPOINT, Pipeline, load_checkpoint
from t2m.synthetic import write_sequence

SYNTH = DEFAULT_CONFIG.parent / "synthetic.yaml"
FAST = ["mapping.iterations=3", "mapping.iterations_first=10", "mapping.pose_iterations=1",
        "run.checkpoint_every=2", "mapping.max_gaussians=2000"]
CLI = ["--config", str(SYNTH), "-q"] + [a for s in FAST for a in ("--set", s)]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seq") / "seq"
    write_sequence(SynthConfig(frames=5, width=160, height=128, seed=2, deform="tool", motion="intermittent",
                               segment_frames=2, pngs=True), out, progress=False)
    return out


def _cfg(*extra: str):
    return load_config(SYNTH, FAST + list(extra))


def _interrupted(sequence: Path, ws: Path, after: int = 3, **kw) -> None:
    """A run stopped (Ctrl-C) after frame ``after``: checkpoint after frame ``after`` - 1 when odd."""
    def stop(rec):
        if rec.frame == after:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Pipeline(sequence, ws, _cfg(), **kw).run(on_frame=stop)


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("t2m: error: "), err
    return err[0]


@pytest.fixture(scope="module")
def interrupted(sequence, tmp_path_factory) -> Path:
    """A workspace of a run stopped after frame 3 (checkpoint after frame 1); copy it to change it."""
    ws = tmp_path_factory.mktemp("interrupted") / "ws"
    _interrupted(sequence, ws)
    return ws


def _copy(ws: Path, to: Path) -> Path:
    import shutil

    shutil.copytree(ws, to)
    return to


@pytest.fixture(scope="module")
def done(sequence, tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("done") / "ws"
    Pipeline(sequence, ws, _cfg()).run()
    return ws


def test_metrics_json_is_strict_json_with_null_for_nan(done):
    text = (done / "metrics.json").read_text()

    def refuse(name):
        raise ValueError(f"bare {name} in metrics.json")

    m = json.loads(text, parse_constant=refuse)
    assert m["frames"][0]["sigma_theta"] is None  # frame 0 has no gate statistic
    from t2m.io.metrics import read_frame_records

    assert np.isnan(read_frame_records(done)[0]["sigma_theta"])
    assert not (done / ".t2m.lock").exists()


def test_a_fresh_run_refuses_an_old_workspace_and_overwrite_clears_it(sequence, done, tmp_path, capsys):
    ws = tmp_path / "ws"
    import shutil

    shutil.copytree(done, ws)
    (ws / "renders" / "000099.png").write_bytes((ws / "renders" / "000000.png").read_bytes())  # another run's
    m = json.loads((ws / "metrics.json").read_text())
    m["eval"] = {"stale": True}
    (ws / "metrics.json").write_text(json.dumps(m))
    (ws / "notes.txt").write_text("mine")
    before = {p: p.read_bytes() for p in ws.rglob("*") if p.is_file()}
    assert main(["run", str(sequence), "--out", str(ws)] + CLI) == 2
    err = _one_error(capsys)
    assert "already holds the outputs of a run" in err and "--overwrite" in err
    assert {p: p.read_bytes() for p in ws.rglob("*") if p.is_file()} == before  # nothing touched
    assert main(["run", str(sequence), "--out", str(ws), "--overwrite"] + CLI) == 0
    assert not (ws / "renders" / "000099.png").exists() and len(list((ws / "renders").glob("*.png"))) == 5
    assert "eval" not in json.loads((ws / "metrics.json").read_text())
    assert (ws / "notes.txt").read_text() == "mine"  # not t2m's: left alone
    assert main(["run", str(sequence), "--out", str(ws), "--overwrite", "--resume"] + CLI) == 2
    assert "--resume and --overwrite" in _one_error(capsys)


def test_forgetting_resume_keeps_the_checkpoint(sequence, interrupted, capsys):
    ws = interrupted
    ckpt = (ws / CHECKPOINT).read_bytes()
    assert main(["run", str(sequence), "--out", str(ws)] + CLI) == 2
    err = _one_error(capsys)
    assert "interrupted run" in err and "--resume" in err
    assert (ws / CHECKPOINT).read_bytes() == ckpt


def test_resume_refuses_other_config_prior_or_images_before_writing(sequence, interrupted, tmp_path, capsys):
    ws = _copy(interrupted, tmp_path / "ws")
    keep = {name: (ws / name).read_bytes() for name in ("config.yaml", "rectification.json", CHECKPOINT)}
    cases = [
        (["--set", "mapping.iterations=5"], "mapping.iterations 3 -> 5"),
        (["--size", "80x64"], "another sequence, size"),
        (["--prior", str(sequence / "groundtruth.txt")], "the pose prior differs (checkpointed run: no prior"),
    ]
    for extra, fragment in cases:
        assert main(["run", str(sequence), "--out", str(ws), "--resume"] + CLI + extra) == 2
        err = _one_error(capsys)
        assert "cannot resume" in err and fragment in err, err
        assert {name: (ws / name).read_bytes() for name in keep} == keep  # check first, write after
    # the same path, other images (the calibration and frame count unchanged)
    import shutil

    other = tmp_path / "other"
    shutil.copytree(sequence, other)
    for i, p in enumerate(sorted((other / "video_frames").glob("*.png"))):
        shutil.copy(sorted((sequence / "video_frames").glob("*.png"))[-1 - i], p)
    state = load_checkpoint(ws)
    real = Pipeline(other, ws, _cfg(), resume=True)
    with pytest.raises(InputError, match="the images differ"):
        real._open()
        real.fingerprints["sequence"] = state["fingerprints"]["sequence"]  # the same path, as if replaced in place
        real._check_resume()
    real.close()
    # what a SIGKILL left mid-write is removed at the next start; the original options resume
    orphans = [ws / ".trajectory.tum.abcd1234.tmp", ws / "renders" / ".000002.png.q1w2e3r4.tmp"]
    for p in orphans:
        p.write_text("half")
    (ws / "mine.tmp").write_text("user file")
    assert main(["run", str(sequence), "--out", str(ws), "--resume"] + CLI) == 0
    ts, _ = read_tum(ws / "trajectory.tum")
    assert np.array_equal(ts, np.arange(5))
    assert not any(p.exists() for p in orphans) and (ws / "mine.tmp").exists()


def test_late_failures_are_found_before_the_first_frame(sequence, tmp_path):
    seen = []
    with pytest.raises(ConfigError, match=r"run\.mesh_voxel"):
        Pipeline(sequence, tmp_path / "a", _cfg("run.mesh_voxel=0")).run(on_frame=seen.append)
    ws = tmp_path / "b"
    ws.mkdir()
    (ws / "metrics.json").write_text("{garbage")
    with pytest.raises(InputError, match=r"metrics\.json: not valid JSON"):
        Pipeline(sequence, ws, _cfg(), resume=True).run(on_frame=seen.append)
    assert seen == []


def _fail_writing(monkeypatch, name: str) -> None:
    """fsync of a temporary of ``name`` fails as on a full disk (Linux: the fd's path in /proc)."""
    real = os.fsync

    def fsync(fd):
        if f"/.{name}." in os.readlink(f"/proc/self/fd/{fd}"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc")
def test_a_full_disk_leaves_the_last_complete_outputs(sequence, tmp_path, monkeypatch, capsys):
    ws = tmp_path / "ws"
    _fail_writing(monkeypatch, "mesh.ply")  # the final exports, after the final tables and checkpoint
    assert main(["run", str(sequence), "--out", str(ws)] + CLI) == 2
    err = _one_error(capsys)
    assert "mesh.ply: cannot write (No space left on device)" in err and str(ws) in err
    # what is there is the last periodic checkpoint's state: tables and checkpoint agree, no final outputs
    state = load_checkpoint(ws)
    ts, _ = read_tum(ws / "trajectory.tum")
    m = json.loads((ws / "metrics.json").read_text())
    assert ts.max() == state["last_frame"] == m["frames"][-1]["frame"] == 3
    assert "exports" not in m and not (ws / "gaussians.ply").exists() and not (ws / "tracks.npz").exists()
    assert not [p for p in ws.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name]


@pytest.mark.parametrize("command", ["run", "odometry", "rectify"])
def test_unwritable_workspaces_are_one_line_errors(sequence, tmp_path, capsys, command):
    f = tmp_path / "file"
    f.write_text("x")
    for out, reason in ((f / "ws", "Not a directory"), (Path("/proc/t2m_ws"), "")):
        assert main([command, str(sequence), "--out", str(out)] + CLI) == 2
        err = _one_error(capsys)
        assert str(out) in err and reason in err, err


def test_synth_and_export_disk_full_are_one_line_errors(done, tmp_path, monkeypatch, capsys):
    def full(fd):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    assert main(["synth", str(tmp_path / "s"), "--frames", "2", "--size", "64x48", "--pngs", "-q"]) == 2
    assert "No space left on device" in _one_error(capsys)
    monkeypatch.undo()
    out = tmp_path / "exp"
    assert main(["export", str(done), "--out", str(out), "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    _fail_writing(monkeypatch, "pointcloud.ply")  # after gaussians.ply and mesh.ply
    assert main(["export", str(done), "--out", str(out), "-q"]) == 2
    assert "No space left on device" in _one_error(capsys)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # all the old exports, no mix
    monkeypatch.undo()
    # two exports of one checkpoint: the same mesh bytes (Open3D's thread order made canonical)
    assert main(["export", str(done), "--mesh", "--out", str(tmp_path / "again"), "-q"]) == 0
    assert (tmp_path / "again" / "mesh.ply").read_bytes() == before["mesh.ply"]


HOLD = ("import sys, time; from t2m.io.workspace import Workspace; lock = Workspace(sys.argv[1]).lock().acquire(); "
        "print('locked', flush=True); time.sleep(60)")


def test_a_second_concurrent_run_fails_naming_the_holder(sequence, tmp_path, capsys):
    ws = tmp_path / "ws"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(ws)], stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert holder.stdout.readline().strip() == "locked"
        assert main(["run", str(sequence), "--out", str(ws)] + CLI) == 2
        err = _one_error(capsys)
        assert f"pid {holder.pid}" in err
    finally:
        holder.kill()
        holder.wait()
    assert sorted(p.name for p in ws.iterdir()) == [".t2m.lock"]  # the refused run wrote nothing


def test_resume_refuses_a_frame_replaced_between_the_first_and_the_last(sequence, tmp_path, capsys):
    # the first and last frames' pixels are hashed; a frame in between is caught by its files
    import shutil

    seq = tmp_path / "seq"
    shutil.copytree(sequence, seq)
    ws = tmp_path / "ws"
    _interrupted(seq, ws)
    vf = seq / "video_frames"
    shutil.copy(vf / "000001l.png", vf / "000002l.png")  # frame 2's left view replaced (frames 0 and 4 untouched)
    assert main(["run", str(seq), "--out", str(ws), "--resume"] + CLI) == 2
    err = _one_error(capsys)
    assert "cannot resume: the files of frame 2 changed since the checkpointed run read them" in err, err
