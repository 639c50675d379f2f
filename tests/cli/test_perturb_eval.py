"""`t2m perturb` and `t2m eval`: reproducible noisy priors; ATE / RPE equal to evo's on the same files; PSNR / SSIM."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from t2m.cli import main as cli_main
from t2m.geometry.se3 import se3_exp
from t2m.io.trajectory import read_tum, write_tum

EVO_TOL = 1e-9
W, H, N = 64, 48, 6


def trajectory(n, seed=0):
    rng = np.random.default_rng(seed)
    T = [se3_exp(np.array([0.01, -0.02, 0.03, 0.1, 0.2, -0.1]))]
    for _ in range(n - 1):
        T.append(T[-1] @ se3_exp(np.r_[rng.normal(scale=1e-3, size=3) + [1e-3, 0, 0], rng.normal(scale=0.01, size=3)]))
    return np.stack(T)


def one_error(capsys, rc, *fragments):
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("t2m: error:"), err
    for f in fragments:
        assert f in err[0], err[0]


# --------------------------------------------------------------------------- perturb
def test_perturb_is_reproducible_and_keeps_the_first_frame(tmp_path, capsys):
    gt = tmp_path / "groundtruth.txt"
    T = trajectory(30)
    rows = np.c_[T[:, :3, 3], Rotation.from_matrix(T[:, :3, :3]).as_quat()]  # StereoMIS: frame tx ty tz qx qy qz qw
    gt.write_text("".join(f"{i} " + " ".join(f"{v:.9f}" for v in row) + "\n" for i, row in enumerate(rows)))
    outs = {}
    for name, extra in (("a", []), ("b", []), ("c", ["--seed", "4"]), ("light", ["--level", "light"]),
                        ("g", ["--model", "gaussian"])):
        out = tmp_path / f"{name}.tum"
        assert cli_main.main(["perturb", str(gt), "--level", "heavy", "--seed", "3", "--out", str(out), *extra]) == 0
        outs[name] = out
    text = capsys.readouterr().out
    assert "wrote" in text and "mean error" in text
    assert outs["a"].read_bytes() == outs["b"].read_bytes()
    assert outs["a"].read_bytes() != outs["c"].read_bytes()
    stamps, clean = read_tum(gt)
    s2, noisy = read_tum(outs["a"])
    np.testing.assert_array_equal(s2, stamps)
    np.testing.assert_allclose(noisy[0], clean[0], atol=1e-12)
    def err(p):
        return np.linalg.norm(read_tum(p)[1][1:, :3, 3] - clean[1:, :3, 3], axis=1).mean()
    assert err(outs["light"]) < 0.3 * err(outs["a"])
    assert 1e-3 < err(outs["a"]) < 2e-2  # heavy: per-axis uniform in +-12 mm -> mean norm ~ 8.5 mm


def test_perturb_bad_input(tmp_path, capsys):
    one_error(capsys, cli_main.main(["perturb", str(tmp_path / "none.txt"), "--out", str(tmp_path / "o.tum")]),
              "none.txt", "not found")
    gt = tmp_path / "gt.tum"
    write_tum(gt, trajectory(5))
    before = gt.read_bytes()
    one_error(capsys, cli_main.main(["perturb", str(gt), "--out", str(gt)]), "is the input file")
    assert gt.read_bytes() == before


# --------------------------------------------------------------------------- eval
def evo_figures(est_file: Path, gt_file: Path) -> dict[str, float]:
    from evo.core import metrics, sync
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(gt_file))
    est = file_interface.read_tum_trajectory_file(str(est_file))
    ref, est = sync.associate_trajectories(ref, est)

    def ape(traj):
        m = metrics.APE(metrics.PoseRelation.translation_part)
        m.process_data((ref, traj))
        return m.get_statistic(metrics.StatisticsType.rmse)

    aligned, origin = copy.deepcopy(est), copy.deepcopy(est)
    aligned.align(ref, correct_scale=False)
    origin.align_origin(ref)
    out = {"ate_rmse_mm": 1e3 * ape(aligned), "ate_rmse_unaligned_mm": 1e3 * ape(est),
           "ate_rmse_origin_mm": 1e3 * ape(origin)}
    for key, rel, k in (("rpe_trans_rmse_mm", metrics.PoseRelation.translation_part, 1e3),
                        ("rpe_rot_rmse_deg", metrics.PoseRelation.rotation_angle_deg, 1.0)):
        r = metrics.RPE(rel, delta=1, delta_unit=metrics.Unit.frames, all_pairs=False)
        r.process_data((ref, est))
        out[key] = k * r.get_statistic(metrics.StatisticsType.rmse)
    return out


def test_eval_agrees_with_evo_and_keeps_other_keys(tmp_path, capsys):
    rng = np.random.default_rng(5)
    gt = trajectory(40, seed=1)
    noise = np.stack([se3_exp(rng.normal(scale=[4e-4] * 3 + [3e-3] * 3)) for _ in gt])
    est = se3_exp(np.array([0.02, 0.01, -0.03, 0.3, -0.1, 0.2])) @ gt @ noise
    ws = tmp_path / "ws"
    ws.mkdir()
    write_tum(ws / "trajectory.tum", est[::2], np.arange(0, 40, 2.0))  # every other frame processed
    write_tum(tmp_path / "gt.tum", gt)
    (ws / "metrics.json").write_text(json.dumps({"summary": {"frames": 20}, "frames": [1, 2]}))
    assert cli_main.main(["eval", str(ws), "--gt", str(tmp_path / "gt.tum")]) == 0
    out = capsys.readouterr().out
    assert "ATE RMSE, SE(3)-aligned [mm]" in out and "skipped" in out
    metrics = json.loads((ws / "metrics.json").read_text())
    assert metrics["summary"] == {"frames": 20} and metrics["frames"] == [1, 2]
    ours = metrics["eval"]["trajectory"]
    assert metrics["eval"]["matched"] == 20 and metrics["eval"]["unmatched"] == 0
    ref = evo_figures(ws / "trajectory.tum", tmp_path / "gt.tum")
    for key, value in ref.items():
        assert abs(ours[key] - value) < EVO_TOL * max(1.0, abs(value)), (key, ours[key], value)
    assert ours["ate_rmse_mm"] < 2.0 < ours["ate_rmse_unaligned_mm"]
    assert "skipped" in metrics["eval"]["images"]


# A tiny rectified StereoMIS-like sequence for the image metrics.
def ini_text() -> str:
    lines = []
    for sec in ("StereoLeft", "StereoRight"):
        kv = {"res_x": W, "res_y": H, "fc_x": 60.0, "fc_y": 60.0, "cc_x": (W - 1) / 2, "cc_y": (H - 1) / 2}
        kv.update({f"kc_{i}": 0 for i in range(8)})
        if sec == "StereoRight":
            kv.update({f"R_{i}": float(i in (0, 4, 8)) for i in range(9)})
            kv.update({"T_0": -5.0, "T_1": 0.0, "T_2": 0.0})
        lines += [f"[{sec}]"] + [f"{k} = {v}" for k, v in kv.items()]
    return "\n".join(lines) + "\n"


def make_sequence(root: Path, poses: np.ndarray) -> Path:
    rng = np.random.default_rng(0)
    (root / "video_frames").mkdir(parents=True)
    (root / "masks").mkdir()
    (root / "StereoCalibration.ini").write_text(ini_text())
    for i in range(N):
        img = cv2.GaussianBlur(rng.integers(0, 256, (H, W, 3)).astype(np.uint8), (5, 5), 1.0)
        cv2.imwrite(str(root / "video_frames" / f"{i:06d}l.png"), img)
        cv2.imwrite(str(root / "video_frames" / f"{i:06d}r.png"), np.roll(img, -3, axis=1))
        mask = np.full((H, W), 255, np.uint8)
        mask[10:30, 20:40] = 0  # a tool
        cv2.imwrite(str(root / "masks" / f"{i:06d}l.png"), mask)
    write_tum(root / "groundtruth.txt", poses)
    return root


def test_eval_image_metrics_from_renders(tmp_path, capsys):
    from t2m.eval.image_metrics import masked_psnr, masked_ssim
    from t2m.io.rectification import open_rectified
    from t2m.io.sources import read_image_rgb
    from t2m.io.workspace import atomic_write_image

    gt = trajectory(N, seed=2)
    seq = make_sequence(tmp_path / "seq", gt)
    ws = tmp_path / "ws"
    assert cli_main.main(["rectify", str(seq), "--out", str(ws)]) == 0
    write_tum(ws / "odometry.tum", gt)  # no trajectory.tum: the fallback is used
    rng = np.random.default_rng(1)
    expected = {}
    with open_rectified(ws) as src:
        for i in (0, 2, 4):
            f = src.frame(i)
            render = np.clip(f.left + rng.normal(scale=0.03, size=f.left.shape), 0, 1)
            render[~f.mask] = 0.0  # tool pixels wrong: they must not count
            u8 = (render * 255 + 0.5).astype(np.uint8)
            atomic_write_image(ws / "renders" / f"{i:06d}.png", u8)
            back = read_image_rgb(ws / "renders" / f"{i:06d}.png")  # float32, as `t2m eval` reads it
            expected[i] = (masked_psnr(back, f.left, f.mask), masked_ssim(back, f.left, f.mask))
    capsys.readouterr()
    assert cli_main.main(["eval", str(ws), "--gt", str(seq)]) == 0
    out = capsys.readouterr().out
    assert "PSNR mean over tissue [dB]" in out
    ev = json.loads((ws / "metrics.json").read_text())["eval"]
    assert ev["estimate"].endswith("odometry.tum") and ev["matched"] == N
    assert ev["trajectory"]["ate_rmse_unaligned_mm"] < 1e-6
    rows = ev["images"]["frames"]
    assert [r["frame"] for r in rows] == [0, 2, 4]
    for r in rows:
        assert r["psnr_db"] == pytest.approx(expected[r["frame"]][0], abs=1e-9)
        assert r["ssim"] == pytest.approx(expected[r["frame"]][1], abs=1e-9)
        assert r["tissue_fraction"] < 0.9
    assert ev["images"]["psnr_mean_db"] == pytest.approx(np.mean([e[0] for e in expected.values()]), abs=1e-9)
    assert 25 < ev["images"]["psnr_mean_db"] < 35


def test_eval_bad_input(tmp_path, capsys):
    ws = tmp_path / "ws"
    ws.mkdir()
    one_error(capsys, cli_main.main(["eval", str(ws), "--gt", str(tmp_path)]), "no trajectory.tum or odometry.tum")
    write_tum(ws / "trajectory.tum", trajectory(5))
    one_error(capsys, cli_main.main(["eval", str(ws), "--gt", str(tmp_path / "nope")]), "nope", "not found")
    write_tum(tmp_path / "far.tum", trajectory(5), np.arange(100.0, 105.0))
    one_error(capsys, cli_main.main(["eval", str(ws), "--gt", str(tmp_path / "far.tum")]), "only 0 of its 5 poses")
    (ws / "metrics.json").write_text("{torn")
    write_tum(tmp_path / "gt.tum", trajectory(5))
    one_error(capsys, cli_main.main(["eval", str(ws), "--gt", str(tmp_path / "gt.tum")]), "metrics.json",
              "not valid JSON")
    assert (ws / "metrics.json").read_text() == "{torn"
    seq = make_sequence(tmp_path / "seq", trajectory(N))
    (seq / "groundtruth.txt").unlink()
    one_error(capsys, cli_main.main(["eval", str(ws), "--gt", str(seq)]), "no groundtruth.txt")
