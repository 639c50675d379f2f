"""`t2m run` end to end on a small synthetic scene: outputs, resume, bad input."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.errors import InputError, TrajectoryError
from t2m.io.trajectory import read_tum, write_tum
from t2m.pipeline import Pipeline
from t2m.synthetic import write_sequence

SYNTH_CONFIG = DEFAULT_CONFIG.parent / "synthetic.yaml"
# Small and fast: 160x128, few iterations (the figures are in tools/, not here).
FAST = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
        "run.checkpoint_every=4", "mapping.max_gaussians=3000"]


@pytest.fixture(scope="module")
def sequence(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("run") / "seq"
    write_sequence(SynthConfig(frames=12, width=160, height=128, seed=1, deform="tool", motion="intermittent",
                               segment_frames=4, pngs=True), out, progress=False)
    return out


def _cfg(*extra: str):
    return load_config(SYNTH_CONFIG, FAST + list(extra))


@pytest.fixture(scope="module")
def full_run(sequence, tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("ws") / "full"
    Pipeline(sequence, ws, _cfg()).run()
    return ws


def test_outputs(full_run):
    ws = full_run
    for name in ("trajectory.tum", "odometry.tum", "gate.csv", "tracks.npz", "posegraph.g2o", "gaussians.ply",
                 "mesh.ply", "pointcloud.ply", "qa.json", "metrics.json", "config.yaml", "rectification.json"):
        assert (ws / name).is_file(), name
    ts, T = read_tum(ws / "trajectory.tum")
    assert np.array_equal(ts, np.arange(12))
    assert len(list((ws / "renders").glob("*.png"))) == 12
    import json

    m = json.loads((ws / "metrics.json").read_text())
    assert len(m["frames"]) == 12 and m["summary"]["frames"] == 12
    assert m["summary"]["psnr_mean"] > 20  # a working map, even with 4 iterations a frame
    assert m["exports"]["gaussians"] > 100
    qa = json.loads((ws / "qa.json").read_text())
    assert qa["mesh"]["min_component_triangles"] == 100 and qa["mesh"]["components"] >= 1
    assert qa["mesh"]["components"] - qa["mesh"]["components_removed"] >= 1


def test_gaussians_ply_re_renders_the_final_map(full_run, sequence):
    """The exported PLY, loaded back and rendered, reproduces the mapper's own final render."""
    import torch

    from t2m.io.ply import read_gaussians_ply
    from t2m.mapping.rasterizer import render
    from t2m.frontend.rectify import StereoRectifier
    from t2m.io.sources import open_sequence

    g = read_gaussians_ply(full_run / "gaussians.ply")
    with open_sequence(sequence) as src:
        rect = StereoRectifier(src.calibration)
    _, T = read_tum(full_run / "trajectory.tum")
    T_c_w = np.linalg.inv(T[-1] @ np.linalg.inv(rect.T_rect_raw))
    f = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float32)  # noqa: E731
    out = render(f(g.means), f(g.quats_wxyz), f(g.log_scales), f(g.opacity_logit),
                 f(np.clip(0.5 + 0.28209479177387814 * g.f_dc, 0, 1)), rect.K, T_c_w, 160, 128)
    import cv2

    saved = cv2.cvtColor(cv2.imread(str(full_run / "renders" / "000011.png")), cv2.COLOR_BGR2RGB) / 255.0
    assert np.abs(out.rgb.numpy() - saved).mean() < 2.0 / 255.0


def test_interrupted_then_resumed_run_gives_the_same_trajectory(full_run, sequence, tmp_path):
    ws = tmp_path / "ws"

    def stop_after_9(rec):
        if rec.frame == 9:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Pipeline(sequence, ws, _cfg()).run(on_frame=stop_after_9)
    # the last checkpoint is after frame 7 (every 4 processed frames); outputs written so far are whole
    ts, _ = read_tum(ws / "trajectory.tum")
    assert ts.max() == 7
    Pipeline(sequence, ws, _cfg(), resume=True).run()
    _, T_resumed = read_tum(ws / "trajectory.tum")
    _, T_full = read_tum(full_run / "trajectory.tum")
    np.testing.assert_allclose(T_resumed, T_full, atol=1e-9)


def test_resume_refuses_a_workspace_of_another_sequence(full_run, tmp_path):
    other = tmp_path / "other"
    write_sequence(SynthConfig(frames=12, width=160, height=128, seed=5, pngs=True), other, progress=False)
    with pytest.raises(InputError, match="another sequence"):
        Pipeline(other, full_run, _cfg(), resume=True).run()


def test_bad_priors_and_folders_are_one_line_errors(sequence, tmp_path, capsys):
    short = tmp_path / "short.txt"
    write_tum(short, np.tile(np.eye(4), (5, 1, 1)))
    unknown = tmp_path / "unknown.txt"
    write_tum(unknown, np.tile(np.eye(4), (13, 1, 1)))
    nan = tmp_path / "nan.txt"
    nan.write_text("0 nan 0 0 0 0 0 1\n")
    for prior, fragment in ((short, "have none"), (unknown, "unknown frames"), (nan, "non-finite")):
        assert main(["run", str(sequence), "--out", str(tmp_path / "ws"), "--prior", str(prior), "-q"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and prior.name in err[0] and fragment in err[0], err
    if os.geteuid() != 0:  # root ignores permissions
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o500)
        assert main(["run", str(sequence), "--out", str(ro), "-q"]) == 2
        assert "not writable" in capsys.readouterr().err
    with pytest.raises(TrajectoryError):
        Pipeline(sequence, tmp_path / "ws2", _cfg(), prior=short).run()


def test_export_from_the_checkpoint_reproduces_the_run(full_run, tmp_path, capsys):
    out = tmp_path / "exp"
    assert main(["export", str(full_run), "--ply", "--colmap", "--out", str(out), "-q"]) == 0
    assert (out / "gaussians.ply").read_bytes() == (full_run / "gaussians.ply").read_bytes()
    import pycolmap

    rec = pycolmap.Reconstruction(str(out / "colmap" / "sparse" / "0"))
    assert rec.num_reg_images() == 12 and rec.num_points3D() > 100
    assert len(list((out / "colmap" / "images").glob("*.png"))) == 12
    # COLMAP's principal point = the rectified K's + 0.5 (pixel centres), read back as t2m's
    from t2m.io.colmap import read_colmap_model
    from t2m.io.rectification import open_rectified

    with open_rectified(full_run) as src:
        K = src.K
    np.testing.assert_allclose(rec.cameras[1].params[2:], K[:2, 2] + 0.5, atol=1e-9)
    np.testing.assert_allclose(read_colmap_model(out / "colmap" / "sparse" / "0")["K"], K, atol=1e-9)
    # the tool masks, one per image, same name and size, 0 on the tool
    import cv2

    images = sorted(p.name for p in (out / "colmap" / "images").glob("*.png"))
    assert sorted(p.name for p in (out / "colmap" / "masks").glob("*.png")) == images
    img = cv2.imread(str(out / "colmap" / "images" / images[5]))
    mask = cv2.imread(str(out / "colmap" / "masks" / images[5]), cv2.IMREAD_UNCHANGED)
    assert mask.shape == img.shape[:2] and set(np.unique(mask)) <= {0, 255} and 0 < (mask == 0).mean() < 0.5
    # the text model beside the binary one, and a PLY at SH degree 3
    assert main(["export", str(full_run), "--ply", "--colmap", "--colmap-text", "--sh-degree", "3", "--out",
                 str(out), "-q"]) == 0
    assert {"cameras.txt", "images.txt", "points3D.txt", "cameras.bin"} <= {p.name for p in
                                                                         (out / "colmap" / "sparse" / "0").iterdir()}
    header = (out / "gaussians.ply").read_bytes().split(b"end_header")[0].decode()
    assert "property float f_rest_44\n" in header and "f_rest_45" not in header
    ws = tmp_path / "empty"
    ws.mkdir()
    assert main(["export", str(ws)]) == 2
    assert "checkpoint" in capsys.readouterr().err


def test_motion_keyframes_map_only_frames_that_moved(sequence, tmp_path):
    ws = tmp_path / "kf"
    Pipeline(sequence, ws, _cfg("run.keyframe_min_flow_px=1.5", "run.keyframe_max_gap=6")).run()
    ts, _ = read_tum(ws / "trajectory.tum")
    assert np.array_equal(ts, np.arange(12))  # the front end still tracks every frame
    import json

    frames = json.loads((ws / "metrics.json").read_text())["frames"]
    mapped = [f["frame"] for f in frames if not f["status"].endswith("not mapped")]
    assert mapped[0] == 0 and 2 <= len(mapped) < 12
    assert np.all(np.diff(mapped) <= 6)  # keyframe_max_gap
    assert sorted(int(p.stem) for p in (ws / "renders").glob("*.png")) == mapped
