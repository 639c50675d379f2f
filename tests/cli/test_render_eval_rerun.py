"""One small `t2m run` (relative paths, --rerun FILE), then eval / export / render from another folder.

Covers issue 14: a portable workspace (3), depth metrics (11), time-resolved renders and PLYs (12), the Rerun
recording read back (13), and --device (7).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig
from t2m.synthetic import write_sequence

FAST = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
        "run.checkpoint_every=0", "mapping.max_gaussians=3000", "run.mesh_voxel=0.002"]
N = 6


def _set(*pairs: str) -> list[str]:
    return [a for p in pairs for a in ("--set", p)]


def _rerun_ok() -> bool:
    from t2m.viz.rerun import rerun_available

    return rerun_available()


@pytest.fixture(scope="module")
def project(tmp_path_factory) -> Path:
    """``proj/seq`` and ``proj/ws`` made from inside ``proj`` with relative paths."""
    root = tmp_path_factory.mktemp("t2m14")
    write_sequence(SynthConfig(frames=N, width=160, height=128, seed=3, deform="breathing", motion="moving",
                               breathing_amplitude=0.003, breathing_period=8, pngs=True), root / "proj" / "seq",
                   progress=False)
    mp = pytest.MonkeyPatch()
    mp.chdir(root / "proj")
    mp.delenv("T2M_DATA", raising=False)
    argv = ["run", "seq", "--out", "ws", "--config", str(DEFAULT_CONFIG.parent / "synthetic.yaml"), "-q",
            "--device", "auto" if not torch.cuda.is_available() else "cpu",
            *_set(*FAST, "run.save_render_depth=true")]
    if _rerun_ok():
        argv += ["--rerun", "live.rrd"]
    assert main(argv) == 0
    mp.undo()
    (root / "elsewhere").mkdir()
    return root


def test_eval_from_another_folder_reports_depth_against_ground_truth(project, monkeypatch, capsys):
    monkeypatch.chdir(project / "elsewhere")
    ws = project / "proj" / "ws"
    assert len(list((ws / "renders" / "depth").glob("*.npy"))) == N
    assert main(["eval", str(ws), "--gt", str(project / "proj" / "seq"), "-q"]) == 0
    out = capsys.readouterr().out
    assert "depth RMSE over tissue [mm]" in out
    d = json.loads((ws / "metrics.json").read_text())["eval"]["depth"]
    assert d["reference"].startswith("ground truth") and d["n"] == N
    assert 0 < d["rmse_mm_mean"] < 5 and 0 < d["abs_rel_mean"] < 0.1 and 0.5 < d["delta_1_25_mean"] <= 1
    assert all(r["n_pixels"] > 1000 for r in d["frames"])


def test_depth_falls_back_to_stereo_depth(project, tmp_path):
    import shutil

    from t2m.eval.depth_metrics import depth_report

    seq = tmp_path / "seq_no_gt"
    shutil.copytree(project / "proj" / "seq", seq)
    shutil.rmtree(seq / "gt" / "depth")
    d = depth_report(project / "proj" / "ws", gt=None, data=seq)
    assert d["reference"].startswith("stereo depth") and d["n"] == N and d["rmse_mm_mean"] > 0


def test_export_frame_ply_from_another_folder(project, monkeypatch, capsys):
    from plyfile import PlyData

    monkeypatch.chdir(project / "elsewhere")
    ws = project / "proj" / "ws"
    assert main(["export", str(ws), "--frame", "0", "--out", "exp", "-q"]) == 0
    first = PlyData.read(str(project / "elsewhere" / "exp" / "gaussians_000000.ply"))["vertex"]
    final = PlyData.read(str(ws / "gaussians.ply"))["vertex"]
    assert 0 < first.count < final.count  # the Gaussians that existed after frame 0
    assert main(["export", str(ws), "--frame", str(N - 1), "--out", "exp", "-q"]) == 0
    last = PlyData.read(str(project / "elsewhere" / "exp" / f"gaussians_{N - 1:06d}.ply"))["vertex"]
    np.testing.assert_array_equal(last["x"], final["x"])  # the last frame is the final state
    capsys.readouterr()
    assert main(["export", str(ws), "--frame", "99", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "--frame 99: not a mapped frame" in err
    # the whole export (mesh, point cloud) also works from here: it re-opens the sequence
    assert main(["export", str(ws), "--pointcloud", "--out", "exp2", "-q"]) == 0


def test_render_frames_and_video(project, monkeypatch):
    monkeypatch.chdir(project / "elsewhere")
    ws = project / "proj" / "ws"
    assert main(["render", str(ws), "--video", "-q", "--out", "r"]) == 0
    r = project / "elsewhere" / "r"
    assert sorted(p.name for p in r.glob("*.png")) == [f"{t:06d}.png" for t in range(N)]
    # the last frame: the run's own render of it (the trajectory's pose is the pose graph's, within 0.3 mm)
    d_last = np.load(r / "depth" / f"{N - 1:06d}.npy")
    np.testing.assert_allclose(d_last, np.load(ws / "renders" / "depth" / f"{N - 1:06d}.npy"), atol=3e-4)
    cap = cv2.VideoCapture(str(r / "video.mp4"))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == N and int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 320
    cap.release()
    # one camera (frame 0's pose, --pose), the map as at frame 0 and as at the last frame: the tissue breathed
    traj = np.loadtxt(ws / "trajectory.tum")
    np.savetxt(project / "elsewhere" / "pose.txt", traj[:1])
    for t in (0, N - 1):
        assert main(["render", str(ws), "--frame", str(t), "--pose", "pose.txt", "--out", "p", "-q"]) == 0
    d0, d1 = (np.load(project / "elsewhere" / "p" / "depth" / f"{t:06d}.npy") for t in (0, N - 1))
    both = (d0 > 0) & (d1 > 0)
    assert both.mean() > 0.5 and float(np.median(np.abs(d0 - d1)[both])) > 2e-4


def test_moved_workspace_and_data(project, tmp_path, monkeypatch, capsys):
    import shutil

    moved = tmp_path / "moved"
    shutil.copytree(project / "proj" / "ws", moved / "ws")  # the data stays behind: absolute path still holds
    assert main(["export", str(moved / "ws"), "--pointcloud", "-q"]) == 0
    shutil.copytree(project / "proj" / "seq", tmp_path / "newdata")
    bad = json.loads((moved / "ws" / "rectification.json").read_text())
    bad["source"], bad["source_rel"] = str(tmp_path / "gone"), "../gone"
    (moved / "ws" / "rectification.json").write_text(json.dumps(bad))
    capsys.readouterr()
    assert main(["eval", str(moved / "ws"), "--gt", str(tmp_path / "newdata"), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(tmp_path / "gone") in err and "--data" in err
    assert main(["eval", str(moved / "ws"), "--gt", str(tmp_path / "newdata"), "--data", str(tmp_path / "newdata"),
                 "-q"]) == 0


@pytest.mark.skipif(not _rerun_ok(), reason="rerun-sdk (t2m[viz]) not installed")
def test_rerun_recording_reads_back(project):
    from t2m.viz.rerun import read_recording

    rec = read_recording(project / "proj" / "live.rrd")
    for entity in ("/world/camera", "/world/camera/image", "/world/camera/render", "/world/camera/depth",
                   "/world/camera/tracks", "/world/trajectory", "/world/gaussians", "/gate/sigma_theta",
                   "/gate/open"):
        assert entity in rec, entity
        assert rec[entity]["frames"] == list(range(N)) or entity == "/world/camera/tracks", entity
    assert rec["/world/camera/tracks"]["frames"]
    n_pts = [len(v) for v in rec["/world/gaussians"]["components"]["Ellipsoids3D:centers"]]
    assert min(n_pts) > 100


@pytest.mark.skipif(not _rerun_ok(), reason="rerun-sdk (t2m[viz]) not installed")
def test_bad_rerun_target_is_one_line_before_the_workspace(tmp_path, capsys, project):
    assert main(["run", str(project / "proj" / "seq"), "--out", str(tmp_path / "ws"), "--rerun", "x.txt", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "t2m: error: --rerun x.txt: expected a .rrd file, 'spawn' or 'serve'"
    assert not (tmp_path / "ws").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU exists: the refusal cannot be shown")
def test_cuda_without_a_gpu_is_one_line(tmp_path, capsys, project):
    assert main(["run", str(project / "proj" / "seq"), "--out", str(tmp_path / "ws"), "--device", "cuda", "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "torch sees no CUDA GPU" in err and not (tmp_path / "ws").exists()
