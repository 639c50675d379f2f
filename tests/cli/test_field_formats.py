"""`t2m export` in the field's formats from one small run: EndoNeRF, nerfstudio, 16-bit depth, per-frame
point clouds, PLY sequences; and `t2m run` on an EndoNeRF folder of a fixed camera."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig
from t2m.synthetic import write_sequence

FAST = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
        "run.checkpoint_every=0", "mapping.max_gaussians=3000", "run.mesh_voxel=0.002"]
N = 6
POSE_TOL = 1e-6  # m / rad: poses_bounds.npy holds float64 millimetres


def _set(*pairs: str) -> list[str]:
    return [a for p in pairs for a in ("--set", p)]


@pytest.fixture(scope="module")
def run_ws(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("t2m36")
    write_sequence(SynthConfig(frames=N, width=160, height=128, seed=3, deform="breathing", motion="moving",
                               breathing_amplitude=0.003, breathing_period=8, pngs=True), root / "seq",
                   progress=False)
    assert main(["run", str(root / "seq"), "--out", str(root / "ws"), "-q",
                 "--config", str(DEFAULT_CONFIG.parent / "synthetic.yaml"), *_set(*FAST)]) == 0
    return root


def test_endonerf_export_reads_back_with_the_same_poses_intrinsics_and_depth(run_ws, tmp_path, capsys):
    from t2m.io.depth import DepthFolder, read_workspace_depth
    from t2m.io.endonerf import endonerf_camera, resample_to_camera
    from t2m.io.monocular import open_mono_sequence
    from t2m.io.rectification import load_rectifier
    from t2m.io.trajectory import load_trajectory

    ws, out = run_ws / "ws", tmp_path / "endo"
    assert main(["export", str(ws), "--endonerf", str(out), "-q"]) == 0
    assert "6 frames, stereo depth" in capsys.readouterr().out
    rect = load_rectifier(ws)
    K_to = endonerf_camera(*rect.size, rect.K[0, 0])
    T_rect = load_trajectory(ws / "trajectory.tum").to("rect", rect.T_rect_raw).T_w_c
    src = open_mono_sequence(out)
    assert src.layout == "endonerf" and len(src) == N
    assert np.allclose(src.calibration.K, K_to) and tuple(src.size) == tuple(rect.size)
    assert np.abs(src.poses - T_rect).max() < POSE_TOL
    maps = DepthFolder(out / "depth", kind="metric")
    for i in range(N):
        want = resample_to_camera(read_workspace_depth(ws, i), rect.K, K_to, nearest=True)
        got = maps.read(i)
        assert np.array_equal(got > 0, want > 0)
        assert np.abs(got - want)[want > 0].max() <= 0.5e-3 + 1e-7  # 16-bit millimetres
    img = cv2.imread(str(out / "images" / "frame-000003.color.png"))
    assert img.shape == (rect.size[1], rect.size[0], 3)


def test_nerfstudio_export(run_ws, tmp_path):
    from t2m.io.nerfstudio import read_transforms
    from t2m.io.rectification import load_rectifier
    from t2m.io.trajectory import load_trajectory

    ws, out = run_ws / "ws", tmp_path / "ns"
    assert main(["export", str(ws), "--nerfstudio", str(out), "-q"]) == 0
    meta = read_transforms(out / "transforms.json")
    rect = load_rectifier(ws)
    T_rect = load_trajectory(ws / "trajectory.tum").to("rect", rect.T_rect_raw).T_w_c
    assert np.allclose(meta["K"], rect.K) and np.abs(meta["T_w_c"] - T_rect).max() < 1e-12
    for key in ("file_path", "depth_file_path", "mask_path"):
        assert all((out / p).is_file() for p in meta[key])
    d = cv2.imread(str(out / meta["depth_file_path"][0]), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and 30 < np.median(d[d > 0]) < 120  # mm: the synthetic tissue is ~6 cm away


def test_depth_png_and_pointclouds_of_rendered_depth(run_ws, tmp_path):
    from t2m.io.depth import read_depth_map

    ws, out = run_ws / "ws", tmp_path / "o"
    assert main(["export", str(ws), "--out", str(out), "--depth-png", "--pointclouds", "--depth-source", "render",
                 "-q"]) == 0
    pngs = sorted((out / "depth_png").glob("*.png"))
    assert len(pngs) == N
    d = read_depth_map(pngs[0])
    assert 0.03 < np.median(d[d > 0]) < 0.12
    plys = sorted((out / "pointclouds").glob("*.ply"))
    assert len(plys) == N
    head = plys[0].read_bytes()[:300].decode("ascii", "replace")
    assert "property float x" in head and "property uchar red" in head
    n = int(head.split("element vertex ")[1].split()[0])
    assert n > 1000


def test_ply_sequence_by_range_and_by_repeated_frame(run_ws, tmp_path, capsys):
    from t2m.io.ply import read_gaussians_ply

    ws = run_ws / "ws"
    assert main(["export", str(ws), "--frames", "0:6:2", "--out", str(tmp_path / "a"), "-q"]) == 0
    assert sorted(p.name for p in (tmp_path / "a").glob("gaussians_*.ply")) == [
        "gaussians_000000.ply", "gaussians_000002.ply", "gaussians_000004.ply"]
    assert "3 frames (0..4)" in capsys.readouterr().out
    assert main(["export", str(ws), "--frame", "1", "--frame", "5", "--out", str(tmp_path / "b"), "-q"]) == 0
    names = sorted(p.name for p in (tmp_path / "b").glob("gaussians_*.ply"))
    assert names == ["gaussians_000001.ply", "gaussians_000005.ply"]
    n1 = len(read_gaussians_ply(tmp_path / "b" / names[0]).means)
    n5 = len(read_gaussians_ply(tmp_path / "b" / names[1]).means)
    assert 0 < n1 <= n5


@pytest.mark.parametrize("frames", ["5:2", "a:b", "0:4:0"])
def test_bad_frames_range_is_one_line(run_ws, frames, capsys):
    assert main(["export", str(run_ws / "ws"), "--frames", frames]) == 2
    assert "--frames" in capsys.readouterr().err


def test_endonerf_run_of_a_fixed_camera_keeps_the_gate_closed(tmp_path):
    """A fixed-camera EndoNeRF folder (as EndoNeRF's pulling / cutting): monocular, metric depth, gate closed."""
    from t2m.io.endonerf import POSES_BOUNDS, endonerf_camera, write_endonerf_frame, write_poses_bounds
    from t2m.io.gate import read_gate_csv
    from t2m.io.monocular import read_mono_calibration

    seq = tmp_path / "seq"
    # breathing of 1 mm over 40 frames (1.6 s at 25 fps): tissue motion as slow as in EndoNeRF's clips
    write_sequence(SynthConfig(frames=N, width=160, height=128, seed=4, deform="breathing", motion="static",
                               breathing_amplitude=0.001, breathing_period=40, pngs=True, mono=True), seq,
                   progress=False)
    calib, _ = read_mono_calibration(seq / "mono" / "camera.yaml")
    K_to = endonerf_camera(160, 128, calib.K[0, 0])
    endo = tmp_path / "endo"
    for i in range(N):
        rgb = cv2.cvtColor(cv2.imread(str(seq / "mono" / "left" / f"{i:06d}.png")), cv2.COLOR_BGR2RGB)
        depth = np.load(seq / "gt" / "depth" / f"{i:06d}.npy")
        tissue = cv2.imread(str(seq / "mono" / "masks" / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE) > 0
        write_endonerf_frame(endo, i, rgb, depth, tissue, calib.K, K_to)
    write_poses_bounds(endo / POSES_BOUNDS, np.tile(np.eye(4), (N, 1, 1)), K_to, (160, 128), (0.03, 0.1))
    ws = tmp_path / "ws"
    assert main(["run", str(endo), "--out", str(ws), "-q", "--config", str(DEFAULT_CONFIG.parent / "synthetic.yaml"),
                 *_set(*FAST)]) == 0
    rec = json.loads((ws / "rectification.json").read_text())
    assert rec["camera"] == "monocular"
    gates = read_gate_csv(ws / "gate.csv")
    assert len(gates) == N - 1 and all(g == 0 for _, _, g in gates)  # frame 0 has no row
    assert main(["eval", str(ws), "--gt", str(endo), "-q", "--no-images", "--no-depth"]) == 0
    ev = json.loads((ws / "metrics.json").read_text())["eval"]
    # the fixed camera's poses_bounds.npy is the ground truth
    assert ev["matched"] == N and ev["trajectory"]["ate_rmse_unaligned_mm"] < 1.0


def test_eval_with_real_dataset_ground_truth(run_ws, tmp_path, capsys):
    """--gt-depth (16-bit PNG of the raw camera) and SCARED frame_data poses give the figures of t2m's own GT."""
    from t2m.io.trajectory import read_tum

    ws, seq = run_ws / "ws", run_ws / "seq"
    assert cv2.imread(str(ws / "summary.png")) is not None  # t2m run's summary figure
    assert main(["render", str(ws), "-q"]) == 0  # WS/render/depth: what eval reads without WS/renders/depth
    gtd = tmp_path / "gt_png"
    gtd.mkdir()
    for i in range(N):
        d = np.load(seq / "gt" / "depth" / f"{i:06d}.npy")
        cv2.imwrite(str(gtd / f"{i:06d}.png"), np.rint(d * 1000).astype(np.uint16))
    fd = tmp_path / "frame_data"
    fd.mkdir()
    _, T = read_tum(seq / "groundtruth.txt")
    for i, T_i in enumerate(T):
        T_mm = T_i.copy()
        T_mm[:3, 3] *= 1000.0
        (fd / f"frame_data{i:06d}.json").write_text(json.dumps({"camera-pose": T_mm.tolist()}))
    assert main(["eval", str(ws), "--gt", str(seq), "--no-images", "-q"]) == 0
    own = json.loads((ws / "metrics.json").read_text())["eval"]
    assert main(["eval", str(ws), "--gt", str(fd), "--gt-depth", str(gtd), "--no-images", "-q"]) == 0
    assert "SCARED frame_data" in capsys.readouterr().out
    ev = json.loads((ws / "metrics.json").read_text())["eval"]
    assert ev["depth"]["prediction"].endswith("render/depth") and ev["depth"]["n"] == N
    assert ev["trajectory"]["ate_rmse_mm"] == pytest.approx(own["trajectory"]["ate_rmse_mm"], abs=1e-6)
    assert ev["depth"]["rmse_mm_mean"] == pytest.approx(own["depth"]["rmse_mm_mean"], abs=0.3)  # 1 mm steps
    assert len(ev["per_frame"]["ate_m"]) == N
    assert np.sqrt(np.mean(np.square(ev["per_frame"]["ate_m"]))) * 1e3 == pytest.approx(ev["trajectory"]["ate_rmse_mm"])
    assert cv2.imread(str(ws / "summary.png")).shape[0] > 500  # rewritten by eval with the errors
    assert main(["eval", str(ws), "--gt-depth", str(gtd), "--depth-unit", "m", "--no-images", "-q"]) == 0
    assert json.loads((ws / "metrics.json").read_text())["eval"]["depth"]["rmse_mm_mean"] > 1e4  # metres: 1000x


def test_eval_needs_some_ground_truth(run_ws, capsys):
    assert main(["eval", str(run_ws / "ws")]) == 2
    assert "--gt or --gt-depth" in capsys.readouterr().err


def test_render_webm_video_and_depth_png(run_ws, tmp_path):
    from t2m.io.depth import read_depth_map

    out = tmp_path / "r"
    assert main(["render", str(run_ws / "ws"), "--frame", "0", "--frame", "1", "--out", str(out), "--depth-png",
                 "--video", str(tmp_path / "v.webm"), "-q"]) == 0
    head = (tmp_path / "v.webm").read_bytes()[:64]
    assert head[:4] == b"\x1a\x45\xdf\xa3" and b"webm" in head  # Matroska / WebM
    cap = cv2.VideoCapture(str(tmp_path / "v.webm"))
    assert int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little") == b"VP90"
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 2
    cap.release()
    png, npy = read_depth_map(out / "depth" / "000001.png"), np.load(out / "depth" / "000001.npy")
    assert np.abs(png - np.where(npy < 65.5, npy, 0))[npy > 0].max() <= 0.5e-3 + 1e-7
    assert main(["render", str(run_ws / "ws"), "--frame", "0", "--video", str(tmp_path / "v.avi"), "-q"]) == 2


def test_run_log_holds_the_full_command_line(run_ws):
    first = (run_ws / "ws" / "run.log").read_text().splitlines()[0]
    assert "--config" in first and "synthetic.yaml" in first and "--set mapping.iterations=4" in first


def test_progress_bars_of_export_and_eval(run_ws, tmp_path, capsys):
    from t2m.config import load_config
    from t2m.eval.evaluate import evaluate_workspace
    from t2m.exports import export_frames
    from t2m.stages import export_workspace

    ws = run_ws / "ws"
    cfg = load_config(ws / "config.yaml")
    export_frames(ws, cfg, tmp_path, depth_png=True, progress=True)
    export_workspace(ws, cfg, tmp_path, ply=False, mesh=True, pointcloud=False, progress=True)
    evaluate_workspace(ws, run_ws / "seq", depth=False, progress=True)
    err = capsys.readouterr().err
    for bar in ("t2m export: frames", "t2m export: mesh (TSDF)", "t2m eval: PSNR / SSIM"):
        assert f"{bar}: 100%" in err, bar


def test_endonerf_export_refuses_stale_frames_and_a_file(run_ws, tmp_path, capsys):
    ws, out = run_ws / "ws", tmp_path / "endo"
    (out / "images").mkdir(parents=True)
    (out / "images" / "frame-000099.color.png").write_bytes(b"")
    assert main(["export", str(ws), "--endonerf", str(out), "-q"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "holds 1 files this export does not write" in err
    (tmp_path / "afile").write_text("")
    assert main(["export", str(ws), "--nerfstudio", str(tmp_path / "afile"), "-q"]) == 2
    assert capsys.readouterr().err.startswith("t2m: error: ")
