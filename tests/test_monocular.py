"""The monocular mode (docs/monocular.md): left view + external depth maps, per-frame affine alignment.

One analytic scene (10 frames, 160x128, the camera moving over the tool scene) written with its
monocular copy (``t2m synth --mono``): learned-looking metric maps, and the same through a known
per-frame affine map of depth and of inverse depth.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from t2m.chain import FrontEnd, MonoFrontEnd
from t2m.cli import main as cli_main
from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.geometry.scale import concrete
from t2m.errors import CalibrationError, InputError
from t2m.eval.trajectory_metrics import ate_sim3, trajectory_errors
from t2m.frontend.monodepth import affine_to_depth, fit_affine
from t2m.geometry.rig import MonoCalibration
from t2m.geometry.se3 import se3_exp
from t2m.io.monocular import open_mono_sequence, read_depth_fits, read_mono_calibration, write_mono_calibration
from t2m.io.rectification import open_rectified
from t2m.io.trajectory import load_trajectory, read_tum
from t2m.stages import run_odometry
from t2m.synthetic import write_sequence

SYNTH_CONFIG = DEFAULT_CONFIG.parent / "synthetic.yaml"
N = 10
#: Scale drift over frames of a relative run: max |median(z_t / z_gt,t) / median(z_0 / z_gt,0) - 1| (the maps
#: carry 1 % noise, a 1 % tilt and a blur; measured 0.4 % for relative maps on this scene).
SCALE_CONSISTENCY = 0.02


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mono") / "seq"
    write_sequence(SynthConfig(frames=N, width=160, height=128, seed=4, deform="tool", motion="moving", pngs=True,
                               mono=True), out, progress=False)
    return out


@pytest.fixture(scope="module")
def stereo_ws(scene, tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("mono") / "stereo"
    # the monocular mode has no rig to derive the `auto` ranges from (it takes the endoscope constants):
    # the stereo run gets the same concrete values, so the two front ends see one configuration
    run_odometry(scene, ws, concrete(load_config(SYNTH_CONFIG)))
    return ws


def mono_config(depth_dir: Path, kind: str = "metric", **extra) -> object:
    cfg = load_config(SYNTH_CONFIG)
    cfg.monocular.enabled, cfg.monocular.depth_dir, cfg.monocular.depth_kind = True, str(depth_dir), kind
    for k, v in extra.items():
        setattr(cfg.monocular, k, v)
    return cfg.validate()


def test_synth_writes_a_monocular_copy(scene):
    mono = scene / "mono"
    assert len(list((mono / "left").glob("*.png"))) == N and (mono / "camera.yaml").is_file()
    affine = json.loads((mono / "depth_affine.json").read_text())["per_frame_a_c"]
    gt0 = np.load(scene / "gt" / "depth" / "000000.npy")
    m = np.load(mono / "depth_metric" / "000000.npy")
    r = np.load(mono / "depth_relative" / "000000.npy")
    valid = gt0 > 0
    assert np.array_equal(m > 0, valid)
    assert 0.005 < np.median(np.abs(m[valid] / gt0[valid] - 1)) < 0.05  # "learned": not the truth
    a, c = affine["relative"][0]
    np.testing.assert_allclose(r[valid], a * m[valid] + c, rtol=1e-5)
    scales = [row[0] for row in affine["relative"]]
    assert np.std(np.log(scales)) > 0.05  # the affine map changes from frame to frame


def test_metric_depth_gives_the_stereo_trajectory(scene, stereo_ws, tmp_path):
    # the left half of the stereo sequence with the stereo run's own depth: the same front end exactly
    r = run_odometry(scene, tmp_path / "same", mono_config(stereo_ws / "depth"))
    assert r["frames"] == N and r["depth_fits"]["statuses"] == {"metric": N}
    st, mo = load_trajectory(stereo_ws / "odometry.tum"), load_trajectory(tmp_path / "same" / "odometry.tum")
    np.testing.assert_allclose(mo.T_w_c, st.T_w_c, atol=1e-12)
    # "learned" metric maps (blurred, noisy) on the monocular copy: close to stereo
    run_odometry(scene / "mono", tmp_path / "learned", mono_config(scene / "mono" / "depth_metric"))
    _, gt = read_tum(scene / "groundtruth.txt")
    learned = load_trajectory(tmp_path / "learned" / "odometry.tum")
    e_st, e_mo = trajectory_errors(st.T_w_c, gt), trajectory_errors(learned.T_w_c, gt)
    assert e_mo.ate_rmse < 2.0 * e_st.ate_rmse + 2e-4, (e_mo.ate_rmse, e_st.ate_rmse)


@pytest.mark.parametrize("kind,folder", [("relative", "depth_relative"), ("inverse-relative", "depth_inverse")])
def test_relative_depth_recovers_a_consistent_scale(scene, tmp_path, kind, folder):
    ws = tmp_path / "ws"
    run_odometry(scene / "mono", ws, mono_config(scene / "mono" / folder, kind, depth_scale=0.0))
    fits = read_depth_fits(ws / "depth_fits.csv")
    assert [f["frame"] for f in fits] == list(range(N)) and fits[0]["status"] == "first"
    assert sum(f["status"] == "fitted" for f in fits) >= N - 2
    # the recovered maps undo the per-frame ones up to one global factor (s_t and b_t trade off against each
    # other over the narrow depth range of a frame, so the depth they give is compared, not s_t a_t):
    ratios = []
    for t in range(N):
        z, gt = np.load(ws / "depth" / f"{t:06d}.npy"), np.load(scene / "gt" / "depth" / f"{t:06d}.npy")
        ok = (z > 0) & (gt > 0)
        ratios.append(np.median(z[ok] / gt[ok]))
    assert np.max(np.abs(np.array(ratios) / ratios[0] - 1.0)) < SCALE_CONSISTENCY, ratios
    # the first frame's median depth is the configured one (depth_scale 0)
    z0 = np.load(ws / "depth" / "000000.npy")
    assert abs(np.median(z0[z0 > 0]) - 0.06) < 1e-6


def test_depth_scale_fixes_the_first_frame(scene, tmp_path):
    a0, c0 = json.loads((scene / "mono" / "depth_affine.json").read_text())["per_frame_a_c"]["relative"][0]
    ws = tmp_path / "ws"
    run_odometry(scene / "mono", ws, mono_config(scene / "mono" / "depth_relative", "relative",
                                                 depth_scale=1.0 / a0))
    z0 = np.load(ws / "depth" / "000000.npy")
    m0 = np.load(scene / "mono" / "depth_metric" / "000000.npy")
    ok = z0 > 0
    np.testing.assert_allclose(z0[ok], m0[ok] + c0 / a0, rtol=1e-4)  # z = S r with b_0 = 0: the map's shift stays


def test_monocular_workspace_reopens_and_eval_prints_sim3(scene, tmp_path, capsys):
    ws = tmp_path / "ws"
    assert cli_main.main(["odometry", str(scene / "mono"), "--out", str(ws), "--monocular", "--depth-dir",
                          str(scene / "mono" / "depth_inverse"), "--depth-kind", "inverse-relative", "-q",
                          "--config", str(SYNTH_CONFIG)]) == 0
    assert "monocular, inverse-relative depth" in capsys.readouterr().out
    assert json.loads((ws / "rectification.json").read_text())["camera"] == "monocular"
    with open_rectified(ws) as src:
        f = src.frame(2)
        assert f.right is None and f.left.shape == (128, 160, 3) and src.fB is None
    cfg = load_config(ws / "config.yaml")
    with FrontEnd.from_workspace(ws, cfg) as fe:
        assert isinstance(fe, MonoFrontEnd) and len(fe) == N
    assert cli_main.main(["eval", str(ws), "--gt", str(scene / "mono"), "--no-images", "--no-depth"]) == 0
    out = capsys.readouterr().out
    assert "ATE RMSE, SE(3)-aligned" in out and "ATE RMSE, Sim(3)-aligned" in out
    report = json.loads((ws / "metrics.json").read_text())["eval"]
    t = report["trajectory"]
    assert report["monocular"] and t["ate_rmse_sim3_mm"] <= t["ate_rmse_mm"] + 1e-9


def test_run_maps_a_monocular_sequence(scene, tmp_path, capsys):
    ws = tmp_path / "run"
    argv = ["run", str(scene / "mono"), "--out", str(ws), "--monocular", "--depth-dir",
            str(scene / "mono" / "depth_relative"), "--depth-kind", "relative", "--end", "4", "-q",
            "--config", str(SYNTH_CONFIG), "--set", "mapping.iterations=3", "--set", "mapping.iterations_first=10",
            "--set", "run.checkpoint_every=2"]
    assert cli_main.main(argv) == 0
    assert "(monocular, relative depth" in capsys.readouterr().out
    assert len(list((ws / "renders").glob("*.png"))) == 4 and (ws / "gaussians.ply").is_file()
    assert len(read_depth_fits(ws / "depth_fits.csv")) == 4
    # a changed depth option is a different run: --resume refuses it
    argv2 = [a if a != "relative" else "inverse-relative" for a in argv]
    assert cli_main.main(argv2[:-2] + ["--resume"]) == 2
    assert "cannot resume" in capsys.readouterr().err


def _bad(tmp_path: Path, scene: Path, name: str, edit) -> Path:
    d = tmp_path / name
    shutil.copytree(scene / "mono" / "depth_relative", d)
    edit(d)
    return d


@pytest.mark.parametrize("case,kind,fragment", [
    ("missing", "relative", "000007.npy: depth map of frame 7 not found"),
    ("size", "relative", "000000.npy: depth map is 80x64 but the frames are 160x128"),
    ("nan", "relative", "000000.npy: 1 NaN or inf values"),
    ("zero", "relative", "000000.npy: the map is zero everywhere"),
    ("millimetres", "metric", "000000.npy: 0.0 % of the map lies within depth.min_depth..max_depth"),
    ("nodir", "relative", "depth folder not found"),
])
def test_bad_depth_dirs_exit_2(scene, tmp_path, capsys, case, kind, fragment):
    def edit(d: Path) -> None:
        z = np.load(d / "000000.npy")
        if case == "missing":
            (d / "000007.npy").unlink()
        elif case == "size":
            np.save(d / "000000.npy", z[::2, ::2])
        elif case == "nan":
            z[5, 5] = np.nan
            np.save(d / "000000.npy", z)
        elif case == "zero":
            np.save(d / "000000.npy", np.zeros_like(z))
        elif case == "millimetres":
            for p in d.glob("*.npy"):
                np.save(p, np.load(scene / "mono" / "depth_metric" / p.name) * 1000.0)

    depth_dir = _bad(tmp_path, scene, case, edit)
    if case == "nodir":
        depth_dir = tmp_path / "nowhere"
    ws = tmp_path / "ws"
    rc = cli_main.main(["odometry", str(scene / "mono"), "--out", str(ws), "--monocular", "--depth-dir",
                        str(depth_dir), "--depth-kind", kind, "-q", "--config", str(SYNTH_CONFIG)])
    err = capsys.readouterr().err
    assert rc == 2 and fragment in err and "Traceback" not in err, err
    assert err.count("t2m: error:") == 1
    # refused before the first frame: nothing written
    assert not (ws / "odometry.tum").exists() and not (ws / "rectification.json").exists()


def test_options_need_each_other(scene, tmp_path, capsys):
    assert cli_main.main(["odometry", str(scene), "--out", str(tmp_path / "a"), "--depth-dir", "x", "-q"]) == 2
    assert "--depth-dir: only with --monocular" in capsys.readouterr().err
    assert cli_main.main(["odometry", str(scene), "--out", str(tmp_path / "b"), "--monocular", "-q"]) == 2
    assert "needs --depth-dir" in capsys.readouterr().err


# --------------------------------------------------------------------------- pieces

def test_fit_affine_recovers_a_known_map_despite_outliers():
    rng = np.random.default_rng(0)
    z = rng.uniform(0.04, 0.09, 300)
    for kind, r in (("relative", 14.0 * z - 0.2), ("inverse-relative", 0.07 / z + 0.1)):
        r = r * (1 + 0.002 * rng.standard_normal(300))
        r[:40] *= rng.uniform(1.3, 2.0, 40)  # 13 % gross outliers
        s, b, inl, status = fit_affine(r, z, kind, 0.03, 200, np.random.default_rng(1))
        assert status == "fitted" and inl[40:].mean() > 0.97 and inl[:40].mean() < 0.2
        zf = affine_to_depth(r[None, 40:].astype(np.float32), s, b, kind)[0]
        np.testing.assert_allclose(zf, z[40:], rtol=0.01)


def test_fit_affine_on_a_flat_map_fits_the_scale_only():
    z = np.full(50, 0.06) * (1 + 1e-4 * np.arange(50))
    s, b, _, status = fit_affine(3.0 * z, z, "relative", 0.03, 50, np.random.default_rng(0), min_spread=0.02)
    assert status == "scale_only" and b == 0.0 and abs(s - 1 / 3.0) < 1e-6
    with pytest.raises(InputError):
        fit_affine(np.array([1.0]), np.array([1.0]), "relative", 0.03, 5, np.random.default_rng(0))


def test_sim3_ate_recovers_a_similarity_and_matches_evo(tmp_path):
    rng = np.random.default_rng(2)
    gt = [np.eye(4)]
    for _ in range(30):
        gt.append(gt[-1] @ se3_exp(rng.normal(scale=[2e-3] * 3 + [1e-2] * 3)))
    gt = np.stack(gt)
    est = gt.copy()
    est[:, :3, 3] = 0.4 * est[:, :3, 3]  # a monocular run at 0.4 x the true scale ...
    est = se3_exp(np.array([0.01, 0.02, -0.01, 0.2, -0.1, 0.3])) @ est  # ... in another frame
    s3 = ate_sim3(est, gt)
    assert s3.rmse < 1e-12 and abs(s3.scale - 2.5) < 1e-9
    assert trajectory_errors(est, gt).ate_rmse > 1e-3  # SE(3) alignment cannot remove a scale
    noisy = est.copy()
    noisy[:, :3, 3] += rng.normal(scale=1e-4, size=(len(est), 3))
    from evo.core import metrics
    from evo.core.trajectory import PosePath3D

    ref, e = PosePath3D(poses_se3=list(gt)), PosePath3D(poses_se3=list(noisy))
    e.align(ref, correct_scale=True)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, e))
    assert abs(ape.get_statistic(metrics.StatisticsType.rmse) - ate_sim3(noisy, gt).rmse) < 1e-9


def test_mono_calibrations_round_trip_and_read(tmp_path):
    K = np.array([[200.0, 0, 80.5], [0, 201.0, 63.5], [0, 0, 1]])
    c = MonoCalibration((160, 128), K, np.array([-0.1, 0.02, 0.001, 0.0, 0.0]))
    write_mono_calibration(tmp_path / "camera.yaml", c)
    back, stereo = read_mono_calibration(tmp_path / "camera.yaml")
    assert not stereo and back.image_size == (160, 128)
    np.testing.assert_array_equal(back.K, K) and np.testing.assert_array_equal(back.dist, c.dist)
    (tmp_path / "left.ini").write_text("[StereoLeft]\nres_x=160\nres_y=128\nfc_x=200\nfc_y=201\ncc_x=80.5\n"
                                       "cc_y=63.5\n" + "".join(f"kc_{i}=0\n" for i in range(8)))
    ini, stereo = read_mono_calibration(tmp_path / "left.ini")
    assert not stereo and np.array_equal(ini.K, K)
    import cv2

    fs = cv2.FileStorage(str(tmp_path / "cv.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 160)
    fs.write("image_height", 128)
    fs.write("K", K)
    fs.write("D", np.zeros((1, 5)))
    fs.release()
    cv, _ = read_mono_calibration(tmp_path / "cv.yaml")
    np.testing.assert_array_equal(cv.K, K)
    (tmp_path / "bad.yaml").write_text("camera: monocular\nwidth: 160\nheight: 128\nfx: 200\nfy: 200\ncx: 80\n")
    with pytest.raises(CalibrationError, match="bad.yaml: missing key cy"):
        read_mono_calibration(tmp_path / "bad.yaml")


def test_left_of_a_stereomis_sequence(scene):
    with open_mono_sequence(scene) as src:  # video_frames/NNNNNNl.png and StereoCalibration.ini's [StereoLeft]
        f = src.frame(3)
        assert len(src) == N and f.right is None and src.has_masks and src.poses is not None
        from t2m.io.sources import read_image_rgb

        np.testing.assert_array_equal(f.left, read_image_rgb(scene / "video_frames" / "000003l.png"))
    cfg = copy.deepcopy(load_config(SYNTH_CONFIG))
    assert not cfg.monocular.enabled


def _video(path: Path, frames: list[np.ndarray]) -> None:
    import cv2

    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (w, h))
    for f in frames:
        vw.write(f)
    vw.release()


def test_plain_and_stacked_videos(tmp_path):
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    top, bottom = np.full((48, 64, 3), 40, np.uint8), np.full((48, 64, 3), 200, np.uint8)
    plain = tmp_path / "plain"
    plain.mkdir()
    _video(plain / "plain.mp4", [top] * 3)
    write_mono_calibration(plain / "camera.yaml", MonoCalibration((64, 48), K, np.zeros(5)))
    with open_mono_sequence(plain) as src:
        assert len(src) == 3 and src.size == (64, 48) and src.frame(1).right is None
        assert abs(float(src.frame(1).left.mean()) - 40 / 255) < 0.02
    # a StereoMIS stacked video with its stereo calibration: the top half is the left view
    stacked = tmp_path / "stacked"
    stacked.mkdir()
    _video(stacked / "stacked.mp4", [np.vstack([top, bottom])] * 3)
    lines = []
    for sec in ("StereoLeft", "StereoRight"):
        lines += [f"[{sec}]", "res_x=64", "res_y=48", "fc_x=60", "fc_y=60", "cc_x=31.5", "cc_y=23.5"]
        lines += [f"kc_{i}=0" for i in range(8)]
        if sec == "StereoRight":
            lines += [f"R_{i}={float(i in (0, 4, 8))}" for i in range(9)] + ["T_0=-5", "T_1=0", "T_2=0"]
    (stacked / "StereoCalibration.ini").write_text("\n".join(lines) + "\n")
    with open_mono_sequence(stacked) as src:
        assert src.size == (64, 48) and abs(float(src.frame(2).left.mean()) - 40 / 255) < 0.02


def test_distorted_camera_is_undistorted_frames_and_maps_alike(tmp_path):
    # the maps are of the raw (distorted) frames: t2m undistorts both with one map
    seq = tmp_path / "seq"
    write_sequence(SynthConfig(frames=8, width=160, height=128, seed=0, deform="tool", motion="moving", pngs=True,
                               mono=True, distort=True), seq, progress=False)
    ws = tmp_path / "ws"
    run_odometry(seq / "mono", ws, mono_config(seq / "mono" / "depth_metric"))
    rec = json.loads((ws / "rectification.json").read_text())
    assert rec["camera"] == "monocular" and not rec["identity"] and any(rec["calibration"]["dist"])
    _, gt = read_tum(seq / "groundtruth.txt")
    est = load_trajectory(ws / "odometry.tum")
    # measured 0.33 mm SE(3) on 12 frames of this rig (stereo: 0.39 mm)
    assert trajectory_errors(est.T_w_c, gt).ate_rmse < 1e-3


def test_a_black_border_is_masked_in_the_monocular_mode_too(scene, tmp_path):
    # the monocular copy with a 12 px black band painted on the left of every frame (a recorded border)
    import cv2

    mono = tmp_path / "mono"
    shutil.copytree(scene / "mono", mono)
    for png in sorted((mono / "left").glob("*.png")):
        img = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        img[:, :12] = 0
        cv2.imwrite(str(png), img)
    with FrontEnd.open(mono, mono_config(mono / "depth_metric")) as front:
        assert front.border is not None and front.border.kind != "none"
        mask = front.frame(0).mask
        assert mask is not None and not mask[:, :10].any() and mask[:, 20:-20].mean() > 0.9
