"""Scale-aware defaults (t2m/geometry/scale.py): the depth range and thresholds from the rig, room scale."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from t2m.config import AUTO, Config, load_config
from t2m.errors import InputError
from t2m.frontend.depth import disparity_range
from t2m.geometry.scale import mesh_scale, resolve_scale, search_mismatch
from t2m.qa.mesh import TSDFFusion

K = np.array([[100.0, 0, 32], [0, 100.0, 24], [0, 0, 1]])


def _disparity(lo: float, hi: float, n: int = 5000, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(lo, hi, n)


def test_defaults_are_auto_and_explicit_values_are_kept():
    cfg = load_config()
    assert cfg.depth.min_depth == AUTO and cfg.align.threshold == AUTO and cfg.run.mesh_voxel == AUTO
    cfg = load_config(overrides=["depth.min_depth=0.03", "depth.max_depth=0.2", "align.threshold=0.002"])
    out, info = resolve_scale(cfg, 1.143, 320, _disparity(18.9, 21.8))
    assert (out.depth.min_depth, out.depth.max_depth, out.align.threshold) == (0.03, 0.2, 0.002)
    assert set(info.resolved) == {"align.min_depth", "align.max_depth"}
    assert (out.align.min_depth, out.align.max_depth) == (0.03, 0.2)
    assert cfg.depth.min_depth == 0.03 and load_config().align.min_depth == AUTO  # the input is not changed


def test_endoscope_rig_gets_the_old_constants():
    # t2m's synthetic default: 320x256, f*B = 1.143 px*m, tissue at 5.7 cm (disparity 18.9..21.8 px)
    out, info = resolve_scale(Config(), 1.143, 320, _disparity(18.9, 21.8))
    assert disparity_range(1.143, out.depth.min_depth, out.depth.max_depth, 320) == (6, 48)  # was (5, 48)
    assert out.align.threshold == pytest.approx(0.002, rel=0.05)  # was 2 mm
    assert out.align.min_depth == out.depth.min_depth and out.align.max_depth == out.depth.max_depth
    assert info.disparity_far_px == pytest.approx(19.0, abs=0.1)


def test_room_scale_rig():
    # EuRoC-like: 752 px wide, f = 458 px, B = 0.11 m; walls 0.5..10 m away (disparity 5..100 px)
    fB = 458 * 0.11
    d = _disparity(5.0, 100.0)
    out, _ = resolve_scale(Config(), fB, 752, d)
    assert out.depth.min_depth == pytest.approx(fB / np.ceil(2 * np.percentile(d, 98)), rel=1e-6)  # 0.26 m
    assert out.depth.max_depth == pytest.approx(3 * fB / np.percentile(d, 2))  # 3x the farthest wall: 22 m
    d0 = np.median(_disparity(5.0, 100.0))
    assert out.align.threshold == pytest.approx(0.7 * (fB / d0) ** 2 / fB, rel=1e-3)  # 13 mm at 0.96 m
    d_min, n = disparity_range(fB, out.depth.min_depth, out.depth.max_depth, 752)
    assert d_min <= 2 and d_min + n - 1 >= 196


def test_tissue_close_to_the_lens_is_searched():
    # a beating heart 4.3 cm in front of a 5.5 mm rig at 360 px (hamlyn_heart): disparities 73..93 px, beyond the
    # width-based bound of a sixth of the width (60 px) that applies only when nothing is observed
    fB, width = 649.8 * 0.00549, 360
    d = _disparity(73.0, 93.0)
    out, info = resolve_scale(Config(), fB, width, d)
    d_min, n = disparity_range(fB, out.depth.min_depth, out.depth.max_depth, width)
    # both ends from the observation, with margins (the near end capped at half the width)
    assert d_min <= 73 / 3 + 1 and d_min + n - 1 >= min(2 * np.percentile(d, 98), width / 2)
    assert info.disparity_near_px == pytest.approx(np.percentile(d, 98))
    assert search_mismatch(info, d_min, d_min + n - 1) is None
    # an explicit range that misses the near tissue is reported, naming both figures
    cfg = load_config(overrides=["depth.min_depth=0.05", "depth.max_depth=0.2"])
    out, info = resolve_scale(cfg, fB, width, d)
    d_min, n = disparity_range(fB, out.depth.min_depth, out.depth.max_depth, width)
    msg = search_mismatch(info, d_min, d_min + n - 1)
    assert msg is not None and "nearer than searched" in msg and f"{d_min}..{d_min + n - 1} px" in msg
    # the nearest depth never asks for more than half the width; without an observation, a sixth of it
    out, _ = resolve_scale(Config(), fB, width, _disparity(150.0, 170.0))
    assert disparity_range(fB, out.depth.min_depth, out.depth.max_depth, width)[0] + 1 <= 181
    assert fB / out.depth.min_depth == pytest.approx(180, abs=0.01)
    out, _ = resolve_scale(Config(), fB, width, None)
    assert fB / out.depth.min_depth == pytest.approx(60, abs=0.01)


def test_depth_coverage_warning():
    from t2m.chain import coverage_warning, depth_coverage

    depth = np.zeros((10, 10), np.float32)
    depth[:2] = 0.05
    mask = np.ones((10, 10), bool)
    mask[5:] = False
    assert depth_coverage(depth, None) == pytest.approx(0.2)
    assert depth_coverage(depth, mask) == pytest.approx(0.4)
    assert coverage_warning([0.9, 0.8]) is None and coverage_warning([]) is None
    msg = coverage_warning([0.05, 0.06, 0.9])
    assert msg is not None and "6 %" in msg and "3 frames" in msg


def test_no_observation_and_contradictions():
    out, info = resolve_scale(Config(), 1.143, 320, None)
    assert out.depth.max_depth == pytest.approx(1.143)  # 1 px of disparity
    assert info.disparity_median_px is None and out.align.threshold > 0
    out, _ = resolve_scale(Config(), 1.143, 320, np.zeros((10, 10)))  # nothing valid: as without
    assert out.depth.max_depth == pytest.approx(1.143)
    with pytest.raises(InputError, match="need depth.min_depth < depth.max_depth"):
        resolve_scale(load_config(overrides=["depth.min_depth=0.5"]), 1.143, 320, _disparity(18.9, 21.8))
    with pytest.raises(InputError, match="fB > 0"):
        resolve_scale(Config(), 0.0, 320)


def test_mesh_scale():
    assert mesh_scale(AUTO, AUTO, np.full((4, 4), 0.06)) == pytest.approx((0.001, 0.004))
    assert mesh_scale(AUTO, AUTO, np.r_[0.0, 3.0, 3.0]) == pytest.approx((0.05, 0.2))
    assert mesh_scale(0.002, AUTO, None) == (0.002, 0.008)
    with pytest.raises(InputError, match="no depth"):
        mesh_scale(AUTO, 0.004, np.zeros(3))


def test_tsdf_beyond_its_range_fuses_nothing_instead_of_an_open3d_error():
    fusion = TSDFFusion(K, 64, 48, voxel=0.001, depth_max=0.5)
    fusion.integrate(np.full((48, 64), 3.0, np.float32), None, np.eye(4))  # a wall at 3 m, range 0.5 m
    assert fusion.frames == 0 and len(fusion.extract_mesh().vertices) == 0
    fusion = TSDFFusion(K, 64, 48, voxel=0.05, depth_max=5.0)
    fusion.integrate(np.full((48, 64), 3.0, np.float32), None, np.eye(4))
    assert len(fusion.extract_mesh().vertices) > 0


def test_export_mesh_of_an_empty_map_is_the_guard_not_a_traceback(tmp_path: Path, caplog):
    from t2m.pipeline import export_mesh

    class Far:  # a map that renders only beyond the configured range
        K, width, height = K, 64, 48

        def render(self, T_w_c):
            return {"alpha": np.ones((48, 64)), "depth": np.full((48, 64), 3.0), "rgb": np.zeros((48, 64, 3))}

    out = export_mesh(Far(), tmp_path / "mesh.ply", [np.eye(4)] * 2, AUTO, AUTO, depth_max=0.2)
    assert out == {"vertices": 0} and not (tmp_path / "mesh.ply").exists()

    class Empty(Far):
        def render(self, T_w_c):
            return {"alpha": np.zeros((48, 64)), "depth": np.zeros((48, 64)), "rgb": np.zeros((48, 64, 3))}

    assert export_mesh(Empty(), tmp_path / "mesh.ply", [np.eye(4)], AUTO, AUTO) == {"vertices": 0}
    # the same far map with the range taken from the map: a mesh
    out = export_mesh(Far(), tmp_path / "mesh.ply", [np.eye(4)], AUTO, AUTO, depth_max=AUTO)
    assert out["vertices"] > 0 and (tmp_path / "mesh.ply").is_file()


def test_room_scale_run_and_export_with_the_defaults(tmp_path: Path, monkeypatch):
    """A rigid scene scaled to room size (x30: 1.8 m away, 15 cm baseline): `t2m run` + `t2m export`, no config.

    The images of a synthetic scene do not change when the world and the baseline are scaled together,
    so the rig's baseline x30 turns the 6 cm endoscopic scene into a 1.8 m room-scale one.
    """
    import dataclasses

    from t2m.cli.main import main
    from t2m.config import SynthConfig
    from t2m.io.calibration import read_stereomis_ini, write_stereomis_ini
    from t2m.io.trajectory import read_tum
    from t2m.synthetic import write_sequence

    seq, ws = tmp_path / "room", tmp_path / "ws"
    write_sequence(SynthConfig(frames=5, width=160, height=128, deform="none", motion="moving", pngs=True), seq,
                   progress=False)
    calib = read_stereomis_ini(seq / "StereoCalibration.ini")
    monkeypatch.setenv("T2M_RIG", "any")  # a 15 cm baseline is no endoscope's
    write_stereomis_ini(seq / "StereoCalibration.ini", dataclasses.replace(calib, T=np.asarray(calib.T) * 30.0))
    fast = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
            "mapping.max_gaussians=3000"]
    assert main(["run", str(seq), "--out", str(ws), "-q", *sum((["--set", s] for s in fast), [])]) == 0
    cfg = load_config(ws / "config.yaml")
    # resolved and recorded: the old constants (3..20 cm) would keep nothing of a scene at 1.8 m
    assert cfg.depth.min_depth < 1.2 and cfg.depth.max_depth > 3.0 and 0.02 < cfg.align.threshold < 0.2
    depth = np.load(sorted((ws / "depth").glob("*.npy"))[0])
    valid = depth[depth > 0]
    assert valid.size > 0.5 * depth.size and 1.6 < np.median(valid) < 2.0  # the tissue at ~1.8 m
    _, T = read_tum(ws / "odometry.tum")
    _, T_gt = read_tum(seq / "groundtruth.txt")
    moved = np.linalg.norm(T[-1][:3, 3] - T[0][:3, 3])
    assert moved == pytest.approx(30 * np.linalg.norm(T_gt[4][:3, 3] - T_gt[0][:3, 3]), rel=0.3)
    assert main(["export", str(ws), "--mesh", "-q"]) == 0
    assert (ws / "mesh.ply").is_file()
