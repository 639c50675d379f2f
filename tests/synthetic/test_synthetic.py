"""Tests of the analytic synthetic scenes (t2m.synthetic, `t2m synth`).

Small sizes (160x128, a few frames) keep the file fast; every check has a known
answer from the scene's construction.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.errors import InputError, T2MError
from t2m.geometry.camera import project, transform_points
from t2m.geometry.se3 import se3_inverse
from t2m.synthetic import motion as mo
from t2m.synthetic.scene import (
    DENT_CENTER_UV,
    SyntheticScene,
    distort_normalized,
    undistort_normalized,
)
from t2m.synthetic.texture import bandlimited_noise
from t2m.synthetic.writer import write_sequence

W, H = 160, 128
PHOTO_TOL = 2.0 / 255.0  # mean absolute stereo warp residual on non-occluded tissue
REPROJ_TOL_PX = 0.01  # GT 3D tracks -> GT 2D tracks
DEPTH_AGREE_M = 2e-4  # right depth at the warped pixel vs the left depth (same z, rectified)


def cfg(**kw) -> SynthConfig:
    base = dict(frames=6, width=W, height=H, deform="tool", motion="moving", seed=0, segment_frames=3)
    base.update(kw)
    return SynthConfig(**base)


@pytest.fixture(scope="module")
def tool_scene() -> SyntheticScene:
    return SyntheticScene(cfg())


@pytest.fixture(scope="module")
def tool_frame(tool_scene):
    return tool_scene.render(5, tracks=True)


# ----------------------------------------------------------------------------- photometry / stereo


def warp_right_to_left(frame, fB: float):
    """Sample the right image at x_r = x - fB / z (rectified rig); return image and validity."""
    z = frame.depth_left.astype(np.float64)
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float64)
    with np.errstate(divide="ignore"):
        xr = np.where(z > 0, xs - fB / z, -1e3)
    mx, my = xr.astype(np.float32), ys.astype(np.float32)
    warped = cv2.remap(frame.right, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    zr = cv2.remap(frame.depth_right, mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    mr = cv2.remap(frame.mask_right.astype(np.uint8), mx, my, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                   borderValue=0)
    # Non-occluded tissue: both pixels are tissue, inside the right image, and the right
    # view sees the same surface there (its depth agrees with the left-derived one).
    ok = frame.mask_left & (mr > 0) & (xr >= 1) & (xr <= W - 2) & (np.abs(zr - z) < DEPTH_AGREE_M)
    return warped, ok


@pytest.mark.parametrize("deform,motion,t", [("tool", "moving", 5), ("breathing", "static", 3)])
def test_right_view_warps_onto_left(deform, motion, t):
    scene = SyntheticScene(cfg(deform=deform, motion=motion))
    fr = scene.render(t)
    fB = scene.rig.K_left[0, 0] * scene.rig.baseline
    warped, ok = warp_right_to_left(fr, fB)
    assert ok.mean() > 0.7, "most tissue pixels should be visible in both views"
    mad = np.abs(warped - fr.left)[ok].mean()
    assert mad < PHOTO_TOL, f"stereo warp residual {mad * 255:.2f}/255"
    # A wrong baseline must fail the same check (the test can fail).
    warped_bad, _ = warp_right_to_left(fr, fB * 1.15)
    assert np.abs(warped_bad - fr.left)[ok].mean() > 2 * mad


def test_texture_is_band_limited_on_screen():
    """Little energy near the Nyquist frequency: one ray per pixel does not alias the texture.

    (The tool's silhouette is point-sampled and does alias; it is masked out.)
    """
    frame = SyntheticScene(cfg(deform="breathing")).render(5)
    g = frame.left.mean(axis=2)
    g = g - g.mean()
    P = np.abs(np.fft.fft2(g * np.outer(np.hanning(H), np.hanning(W)))) ** 2
    fy = np.fft.fftfreq(H)[:, None]
    fx = np.fft.fftfreq(W)[None, :]
    f = np.hypot(fx, fy)
    high = P[f > 0.3].sum() / P[f > 0].sum()
    assert high < 1e-3, f"{high:.3%} of the image energy above 0.3 cycles/px"


def test_bandlimited_noise_spectrum():
    n = bandlimited_noise(np.random.default_rng(0), (256, 256), 8.0, 64.0)
    assert abs(float(n.std()) - 1.0) < 1e-5 and abs(float(n.mean())) < 1e-6
    P = np.abs(np.fft.fft2(n)) ** 2
    f = np.hypot(np.fft.fftfreq(256)[:, None], np.fft.fftfreq(256)[None, :])
    assert P[f > 2.0 / 8.0].sum() / P.sum() < 1e-6
    with pytest.raises(InputError):
        bandlimited_noise(np.random.default_rng(0), (8, 8), 1.0, 4.0)


# ----------------------------------------------------------------------------- tracks


def test_tracks_reproject_and_visibility(tool_scene):
    scene = tool_scene
    n_checked = 0
    for t in (0, 5):
        fr = scene.render(t, tracks=True)
        tr = fr.tracks
        T_c_w = se3_inverse(scene.pose_left(t))
        P_c = transform_points(T_c_w, tr["points_3d"])
        np.testing.assert_allclose(P_c, tr["points_cam"], atol=1e-12)
        uv, z = project(P_c, scene.K)
        vis = tr["visible"]
        assert vis.mean() > 0.6
        err = np.abs(uv[vis] - tr["points"][vis]).max()
        assert err < REPROJ_TOL_PX, f"GT tracks reproject with {err} px error"
        # The visible flag agrees with the rendered depth / mask at the nearest pixel.
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= H - 1)
        xi = np.clip(np.rint(uv[:, 0]), 0, W - 1).astype(int)
        yi = np.clip(np.rint(uv[:, 1]), 0, H - 1).astype(int)
        d_pix = fr.depth_left[yi, xi]
        m_pix = fr.mask_left[yi, xi]
        seen_by_render = inside & m_pix & (np.abs(d_pix - z) < 1e-3)
        agree = (seen_by_render == vis)[inside].mean()
        assert agree > 0.98, f"visible flag agrees with the depth map on only {agree:.1%}"
        # Away from silhouettes the agreement is exact.
        grown = cv2.erode(fr.mask_left.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        clean = inside & grown[yi, xi]
        assert np.all(vis[clean]), "tracks on clean tissue must be visible"
        np.testing.assert_allclose(d_pix[clean], z[clean], atol=1e-3)
        n_checked += int(clean.sum())
        if t == 5:
            assert (~vis & inside).any(), "the tool should hide some track points"
            hidden = inside & ~vis & grown[yi, xi]  # hidden although on clean tissue: self-occlusion only
            assert np.all(d_pix[hidden] < z[hidden] - 1e-4)
    assert n_checked > 100


def test_material_point_barycentric_matches_vertices(tool_scene):
    """A track point placed on a vertex moves exactly with that vertex."""
    s = tool_scene
    k = len(s.vertex_uv) // 2 + 17
    V = s.vertices(4)
    P = s.material_to_world(s.vertex_uv[k : k + 1], 4)
    np.testing.assert_allclose(P[0], V[k], atol=1e-12)
    # Inside a triangle the mesh (the GT surface) differs from the analytic field only by its
    # piecewise-linear approximation: h'' h^2 / 8 < 10 um at 1 mm spacing.
    for uv in (np.array([[-0.0203, -0.0107]]), DENT_CENTER_UV[None] + 0.0043):
        analytic = s._rest_surface(uv)[0] + s.displacement(uv, 4)
        assert np.linalg.norm(s.material_to_world(uv, 4) - analytic) < 1e-5


# ----------------------------------------------------------------------------- deformation


def test_none_has_exactly_zero_deformation():
    scene = SyntheticScene(cfg(deform="none", motion="static", frames=5))
    V0 = scene.vertices(0)
    for t in range(1, 5):
        assert np.array_equal(scene.vertices(t), V0)
    assert np.array_equal(V0, scene.rest_vertices)
    assert not np.any(scene.displacement(scene.track_uv, 3))
    fr0, fr4 = scene.render(0), scene.render(4)
    assert np.array_equal(fr0.left, fr4.left) and np.array_equal(fr0.depth_left, fr4.depth_left)
    assert fr0.mask_left.all(), "no tool without deform=tool"


def test_breathing_amplitude_and_direction():
    c = cfg(deform="breathing", motion="static", frames=41, breathing_period=40.0)
    scene = SyntheticScene(c)
    disp = np.stack([scene.vertices(t) - scene.rest_vertices for t in (0, 5, 10, 15, 20, 30)])
    mag = np.linalg.norm(disp, axis=-1)
    assert np.all(mag[0] == 0), "frame 0 is the rest state"
    assert 1e-3 < mag.max() < 3e-3, f"max breathing displacement {mag.max() * 1e3:.2f} mm"
    assert abs(mag.max() - c.breathing_amplitude) < 1e-4
    n0 = scene._normal0
    d = disp[2]  # quarter period: the peak
    along = np.abs(np.sum(d * n0, -1)) / np.linalg.norm(d, axis=-1)
    assert along.min() > 0.95, "breathing is mostly along the normal"
    # Spatially smooth: neighbouring vertices move almost alike.
    G = d.reshape(len(scene.grid_v), len(scene.grid_u), 3)
    assert np.abs(np.diff(G, axis=1)).max() < 5e-5  # < 5 % strain


def test_dent_only_with_tool():
    c_tool, c_breath = cfg(deform="tool", motion="static"), cfg(deform="breathing", motion="static")
    s_tool, s_breath = SyntheticScene(c_tool), SyntheticScene(c_breath)
    t = 4
    centre = DENT_CENTER_UV[None]
    diff = s_tool.displacement(centre, t) - s_breath.displacement(centre, t)
    depth = mo.dent_depth_at(t, c_tool.dent_depth, c_tool.dent_period)
    assert abs(np.linalg.norm(diff) - depth) < 1e-12
    mesh_diff = s_tool.material_to_world(centre, t) - s_breath.material_to_world(centre, t)
    assert np.linalg.norm(mesh_diff - diff) < 1e-5  # the mesh rounds the Gaussian's peak by ~3 um
    assert diff[0, 2] > 0, "the dent presses away from the camera"
    far = centre + np.array([[0.04, 0.0]])  # 5 radii away: no dent
    assert np.linalg.norm(s_tool.material_to_world(far, t) - s_breath.material_to_world(far, t)) < 1e-6
    # The dent depth changes over time.
    assert mo.dent_depth_at(0, 0.004, 30.0) != mo.dent_depth_at(15, 0.004, 30.0)
    assert s_breath.tool_vertices(t) is None


def test_tool_mask_covers_tool_pixels(tool_frame):
    for rgb, mask in ((tool_frame.left, tool_frame.mask_left), (tool_frame.right, tool_frame.mask_right)):
        tool = ~mask
        assert 0.01 < tool.mean() < 0.3, f"tool covers {tool.mean():.1%} of the view"
        r, g = rgb[..., 0], rgb[..., 1]
        greyish = g > 0.9 * r  # steel: G ~ R; tissue: G < 0.7 R
        assert np.all(~mask[greyish]), "grey (tool-coloured) pixels must be masked out"
        assert greyish[tool].mean() > 0.95, "masked-out pixels are the grey tool"
        assert (g / r)[mask].max() < 0.75, "tissue pixels are reddish"
        assert np.all(tool_frame.depth_left > 0)


# ----------------------------------------------------------------------------- camera motion


def test_intermittent_static_segments_are_bitwise_still():
    L = 4
    scene = SyntheticScene(cfg(motion="intermittent", frames=4 * L + 2, segment_frames=L))
    T = scene.poses_left()
    moving = scene.camera_moving()
    assert not moving[0]
    for t in range(1, len(T)):
        seg = t // L
        if seg % 2 == 0:
            assert np.array_equal(T[t], T[t - 1]) and not moving[t], f"frame {t} should be still"
        else:
            assert moving[t], f"frame {t} should move"
            assert np.linalg.norm(T[t][:3, 3] - T[t - 1][:3, 3]) > 1e-7
    # The velocity ramps in and out: the middle of a moving segment is fastest.
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    seg1 = steps[L - 1 : 2 * L - 1]  # motion into frames L..2L-1
    assert seg1.argmax() not in (0, L - 1)
    # Tissue keeps deforming while the camera is still.
    assert not np.array_equal(scene.vertices(1), scene.vertices(2))


def test_moving_and_static_paths():
    s = SyntheticScene(cfg(motion="moving", frames=40, deform="none"))
    T = s.poses_left()
    assert np.array_equal(T[0], np.eye(4)), "world frame = left camera of frame 0"
    assert s.camera_moving()[1:].all()
    travel = np.linalg.norm(T[-1][:3, 3] - T[0][:3, 3])
    assert 3e-3 < travel < 3e-2, f"travel {travel * 1e3:.1f} mm"
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, s.cfg.speed, rtol=0.01)  # arc-length parametrised, no sharp turns
    ang = np.degrees(np.arccos(np.clip((np.trace(T[-1][:3, :3]) - 1) / 2, -1, 1)))
    assert 0.3 < ang < 10.0, f"rotation {ang:.2f} deg"
    for Ti in T:  # proper rotations
        np.testing.assert_allclose(Ti[:3, :3] @ Ti[:3, :3].T, np.eye(3), atol=1e-12)
    st = SyntheticScene(cfg(motion="static", frames=5))
    assert all(np.array_equal(p, np.eye(4)) for p in st.poses_left()) and not st.camera_moving().any()


def test_tissue_fills_every_view_while_moving():
    s = SyntheticScene(cfg(motion="moving", frames=60, width=64, height=48, deform="none", distort=True))
    for t in range(0, 60, 6):
        fr = s.render(t)
        assert (fr.depth_left > 0).all() and (fr.depth_right > 0).all(), f"frame {t} sees past the tissue"


# ----------------------------------------------------------------------------- distortion


def test_undistort_inverts_distort():
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.8, 0.8, (500, 2))
    dist = np.array([-0.12, 0.05, 0.0012, -0.0008, 0.0])
    back = distort_normalized(undistort_normalized(xy, dist), dist)
    assert np.abs(back - xy).max() < 1e-12
    und = cv2.undistortPoints(xy[:, None, :], np.eye(3), dist).reshape(-1, 2)
    assert np.abs(und - undistort_normalized(xy, dist)).max() < 1e-3  # OpenCV's 5-iteration default is coarse


def test_distorted_rig_projects_with_opencv(tmp_path):
    from t2m.io.calibration import read_stereomis_ini

    c = cfg(distort=True, frames=3, motion="moving", pngs=True, noise_sigma=0.0)
    scene = SyntheticScene(c)
    write_sequence(c, tmp_path / "d", progress=False)
    calib = read_stereomis_ini(tmp_path / "d" / "StereoCalibration.ini")
    assert np.any(calib.dist_left != 0) and np.any(calib.dist_right != 0)
    ang = np.degrees(np.arccos(np.clip((np.trace(calib.R) - 1) / 2, -1, 1)))
    assert 0.5 < ang < 1.5
    np.testing.assert_allclose(calib.K_left, scene.rig.K_left, rtol=1e-12)
    fr = scene.render(2)
    T_c_w = se3_inverse(scene.pose_left(2))
    ys, xs = np.mgrid[0:H:7, 0:W:9]
    sel = fr.mask_left[ys, xs]
    xs, ys = xs[sel], ys[sel]
    # The hit's material point, moved to the world by the mesh, projected by OpenCV's model.
    P_w = scene.material_to_world(fr.uv_left[ys, xs], 2)
    P_c = transform_points(T_c_w, P_w)
    uv, _ = cv2.projectPoints(P_c, np.zeros(3), np.zeros(3), calib.K_left, calib.dist_left)
    err = np.abs(uv.reshape(-1, 2) - np.stack([xs, ys], 1)).max()
    assert err < 1e-3, f"distorted GT point reprojects {err} px off its pixel"
    # Same for the right camera, through the rig extrinsics.
    P_r = P_c @ calib.R.T + calib.T
    fr_uv_r, _, inside = scene.project(P_w, 2, "right")
    uv_r, _ = cv2.projectPoints(P_r, np.zeros(3), np.zeros(3), calib.K_right, calib.dist_right)
    assert np.abs(uv_r.reshape(-1, 2)[inside] - fr_uv_r[inside]).max() < 1e-6


# ----------------------------------------------------------------------------- determinism / writing


def test_seed_determinism():
    a = SyntheticScene(cfg(seed=3)).render(2)
    b = SyntheticScene(cfg(seed=3)).render(2)
    c = SyntheticScene(cfg(seed=4)).render(2)
    assert np.array_equal(a.left, b.left) and np.array_equal(a.depth_right, b.depth_right)
    assert np.abs(a.left - c.left).mean() > 0.03, "a different seed gives a different texture"


def test_write_read_roundtrip_and_identical_reruns(tmp_path):
    from t2m.io.sources import open_sequence

    c = cfg(frames=4, motion="intermittent", segment_frames=2, pngs=True)
    r1 = write_sequence(c, tmp_path / "a", progress=False)
    write_sequence(c, tmp_path / "b", progress=False)
    assert r1.frames == 4 and r1.video is None
    for rel in ("video_frames/000003l.png", "gt/depth/000002.npy", "gt/tracks.npz", "masks/000001l.png",
                "groundtruth.txt"):
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    out = tmp_path / "a"
    with open_sequence(out) as src:
        assert len(src) == 4 and tuple(src.size) == (W, H)
        np.testing.assert_allclose(src.poses, np.load(out / "gt" / "poses_left.npy"), atol=1e-9)
        frames = list(src)
    assert frames[1].mask is not None
    assert np.array_equal(frames[1].mask, cv2.imread(str(out / "masks/000001l.png"), 0) > 0)
    clean = cv2.cvtColor(cv2.imread(str(out / "gt/left/000001.png")), cv2.COLOR_BGR2RGB).astype(np.float32) / 255
    resid = frames[1].left - clean
    assert 1.0 / 255 < resid.std() < 3.0 / 255, "written frames carry noise_sigma noise"
    tr = np.load(out / "gt" / "tracks.npz")
    Tn, N = tr["visible"].shape
    assert Tn == 4 and tr["points"].shape == (4, N, 2) and tr["points"].dtype == np.float32
    assert tr["points_3d"].shape == (4, N, 3) and tr["points_3d"].dtype == np.float64
    assert np.array_equal(tr["frames"], np.arange(4))
    lines = (out / "gt" / "camera_moving.csv").read_text().split()
    assert lines[0] == "frame,camera_moving" and lines[1:] == ["0,0", "1,0", "2,1", "3,1"]
    meta = json.loads((out / "scene.json").read_text())
    assert meta["seed"] == 0 and meta["image_size"] == [W, H] and meta["config"]["deform"] == "tool"
    assert abs(meta["fB"] - meta["K_left"][0][0] * meta["baseline"]) < 1e-12
    assert np.load(out / "gt" / "depth_right" / "000000.npy").dtype == np.float32


def test_video_layout_and_overwrite(tmp_path):
    from t2m.io.sources import open_sequence

    out = tmp_path / "seq"
    c = cfg(frames=3)
    res = write_sequence(c, out, progress=False)
    assert res.video == out / "seq.mp4" and res.video.is_file()
    assert not (out / ".synth_tmp").exists()
    with open_sequence(out) as src:
        assert len(src) == 3 and tuple(src.size) == (W, H) and src.poses.shape == (3, 4, 4)
    with pytest.raises(InputError, match=str(out)):
        write_sequence(c, out, progress=False)
    (out / "keep.txt").write_text("user file")
    write_sequence(cfg(frames=2, pngs=True), out, overwrite=True, progress=False)
    assert not (out / "seq.mp4").exists() and (out / "keep.txt").exists()
    assert len(list((out / "gt" / "depth").iterdir())) == 2


def test_cli(tmp_path, capsys):
    from t2m.cli.main import main
    from t2m.cli.common import parse_size

    assert parse_size("320x256") == (320, 256)
    for bad in ("320", "0x5", "axb", "320x"):
        with pytest.raises(T2MError, match="--size"):
            parse_size(bad)
    out = tmp_path / "cli"
    rc = main(["synth", str(out), "--frames", "2", "--size", "96x64", "--deform", "breathing", "--motion", "static",
               "--pngs", "-q", "--set", "synth.seed=5", "--set", "synth.frames=9"])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "2 frames 96x64" in printed and printed.count("\n") == 1
    meta = json.loads((out / "scene.json").read_text())
    assert meta["seed"] == 5 and meta["frames"] == 2, "flags override --set"
    assert main(["synth", str(out), "--size", "320"]) == 2
    assert "--size" in capsys.readouterr().err
    assert main(["synth", str(out), "--frames", "2", "--size", "96x64"]) == 2  # not empty
    assert main(["synth", str(out), "--frames", "2", "--size", "96x64", "--overwrite", "-q"]) == 0


def test_bad_config_is_input_error():
    with pytest.raises(InputError, match="deform"):
        SyntheticScene(cfg(deform="melting"))
    s = SyntheticScene(cfg(frames=2))
    with pytest.raises(InputError, match="frame index"):
        s.render(2)
    with pytest.raises(InputError, match="outside"):
        s.barycentric(np.array([[1.0, 0.0]]))


def test_distorted_pair_rectifies_with_opencv():
    """cv2.stereoRectify on the written calibration row-aligns the rendered raw views."""
    scene = SyntheticScene(cfg(distort=True, deform="breathing", frames=3))
    fr = scene.render(2)
    rig = scene.rig
    R1, R2, P1, P2, _, _, _ = cv2.stereoRectify(
        rig.K_left, rig.dist_left, rig.K_right, rig.dist_right, (W, H), rig.R, rig.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    m1 = cv2.initUndistortRectifyMap(rig.K_left, rig.dist_left, R1, P1, (W, H), cv2.CV_32FC1)
    m2 = cv2.initUndistortRectifyMap(rig.K_right, rig.dist_right, R2, P2, (W, H), cv2.CV_32FC1)
    rect_l = cv2.remap(fr.left, *m1, cv2.INTER_LINEAR)
    rect_r = cv2.remap(fr.right, *m2, cv2.INTER_LINEAR)
    # GT depth of each rectified-left pixel: the raw pixel it comes from, lifted exactly.
    raw_xy = np.stack(m1, -1).astype(np.float64)
    z_raw = cv2.remap(fr.depth_left, *m1, cv2.INTER_LINEAR)
    xy_n = undistort_normalized((raw_xy - rig.K_left[:2, 2]) / np.diag(rig.K_left)[:2], rig.dist_left)
    P_raw = np.concatenate([xy_n, np.ones((H, W, 1))], -1) * z_raw[..., None]
    z_rect = (P_raw @ R1.T)[..., 2]
    ys, xs = np.mgrid[0:H, 0:W].astype(np.float32)
    with np.errstate(divide="ignore"):
        xr = (xs + P2[0, 3] / np.where(z_rect > 0, z_rect, np.inf)).astype(np.float32)
    warped = cv2.remap(rect_r, xr, ys, cv2.INTER_LINEAR)
    ok = (z_raw > 0) & (xr > 2) & (xr < W - 3) & (xs > 2) & (xs < W - 3) & (ys > 2) & (ys < H - 3)
    assert ok.mean() > 0.6
    mad = np.abs(warped - rect_l)[ok].mean()
    assert mad < 3.0 / 255, f"rectified stereo residual {mad * 255:.2f}/255"
    # Without the distortion model the same check fails: the lens model is really in the images.
    R1b, R2b, P1b, P2b, _, _, _ = cv2.stereoRectify(
        rig.K_left, np.zeros(5), rig.K_right, np.zeros(5), (W, H), rig.R, rig.T.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=0
    )
    m1b = cv2.initUndistortRectifyMap(rig.K_left, np.zeros(5), R1b, P1b, (W, H), cv2.CV_32FC1)
    m2b = cv2.initUndistortRectifyMap(rig.K_right, np.zeros(5), R2b, P2b, (W, H), cv2.CV_32FC1)
    bad = cv2.remap(cv2.remap(fr.right, *m2b, cv2.INTER_LINEAR), xr, ys, cv2.INTER_LINEAR)
    assert np.abs(bad - cv2.remap(fr.left, *m1b, cv2.INTER_LINEAR))[ok].mean() > 2 * mad


def test_stride_keeps_every_kth_frame_of_a_longer_sequence():
    from t2m.synthetic import SyntheticScene

    for deform, motion in (("breathing", "moving"), ("heartbeat", "intermittent")):
        long = SyntheticScene(SynthConfig(frames=31, width=64, height=48, motion=motion, deform=deform))
        strided = SyntheticScene(SynthConfig(frames=6, stride=6, width=64, height=48, motion=motion, deform=deform))
        assert np.array_equal(long.poses_left()[::6], strided.poses_left())
        uv = np.random.default_rng(0).uniform(-0.01, 0.01, (5, 2))
        assert np.array_equal(long.displacement(uv, 18), strided.displacement(uv, 3))
    assert np.linalg.norm(np.diff(strided.poses_left()[:, :3, 3], axis=0), axis=1).max() > 0
