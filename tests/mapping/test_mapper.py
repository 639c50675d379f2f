"""The online mapper on small synthetic scenes (160×128): properties the design locks in."""

import logging

import numpy as np
import pytest
import torch

from t2m.config import Config, MappingConfig, SynthConfig
from t2m.errors import InputError
from t2m.geometry.se3 import pose_distance, se3_exp
from t2m.mapping import losses
from t2m.mapping.mapper import Mapper, PrevFrame
from t2m.synthetic import SyntheticScene

W, H = 160, 128


def _cfg(**kw):
    base = dict(iterations_first=80, iterations=10, pose_iterations=5)
    base.update(kw)
    return MappingConfig(**base)


@pytest.fixture(scope="module")
def rigid():
    sc = SyntheticScene(SynthConfig(frames=6, width=W, height=H, deform="none", motion="moving"))
    frames = [sc.render(t, tracks=True) for t in range(6)]
    m = Mapper(sc.K, W, H, _cfg())
    r0 = m.process(0, frames[0].left, frames[0].depth_left, frames[0].mask_left, frames[0].T_w_c, False)
    return sc, frames, m.state_dict(), r0


def _mapper(sc, state, **kw):
    m = Mapper(sc.K, W, H, _cfg(**kw))
    m.load_state_dict(state)
    return m


def _corr(fa, fb):
    vis = fa.tracks["visible"] & fb.tracks["visible"]
    return fa.tracks["points"][vis], fb.tracks["points"][vis], np.ones(int(vis.sum()), np.float32)


def _scene_tensors(m):
    d = m.deformation
    return [t.clone() for t in (m.gaussians.means, m.gaussians.f_dc, m.gaussians.opacity_logits,
                                m.gaussians.log_scales, m.gaussians.quats, d.translation, d.dquat)]


def _same(a, b):
    return all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(a, b))


def _perturb(T, seed=0, trans=1e-3, rot_deg=0.5):
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=3), rng.normal(size=3)
    xi = np.concatenate([trans * a / np.linalg.norm(a), np.deg2rad(rot_deg) * b / np.linalg.norm(b)])
    return T @ se3_exp(xi)


def test_first_frame_fits_and_reports(rigid):
    sc, frames, state, r0 = rigid
    assert r0.status == "first" and r0.n_gaussians > 1500 and r0.n_anchors >= 1
    assert r0.psnr >= 30.0
    assert np.array_equal(r0.T_w_c, frames[0].T_w_c)
    assert r0.render.shape == (H, W, 3) and r0.render.dtype == np.float32
    assert r0.n_anchors == len(range(0, r0.n_added, 64))  # 1 in anchor_subsample


def test_rigid_gt_poses_keep_psnr(rigid):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    for t in (1, 2):
        r = m.process(t, frames[t].left, frames[t].depth_left, frames[t].mask_left, frames[t].T_w_c, False,
                      _corr(frames[t - 1], frames[t]))
        assert r.status == "mapped" and r.psnr >= 30.0


def test_gate_closed_pose_bitwise_unchanged(rigid):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    T_init = _perturb(frames[2].T_w_c)
    r = m.process(2, frames[2].left, frames[2].depth_left, frames[2].mask_left, T_init, False,
                  _corr(frames[0], frames[2]))
    assert not r.pose_optimised and np.array_equal(r.T_w_c, T_init)


def test_pose_refinement_reduces_perturbed_error(rigid):
    sc, frames, state, _ = rigid
    # all 20 joint steps (converge_floor off): the injected 1 mm / 0.5 deg is far above a front end's error
    m = _mapper(sc, state, iterations=20, pose_iterations=40, converge_floor=0.0)
    T_gt = frames[2].T_w_c
    T_init = _perturb(T_gt)
    r = m.process(2, frames[2].left, frames[2].depth_left, frames[2].mask_left, T_init, True,
                  _corr(frames[0], frames[2]))
    e0 = pose_distance(T_init, T_gt)
    e1 = pose_distance(r.T_w_c, T_gt)
    assert r.pose_optimised
    assert e1[0] < 0.5 * e0[0] and e1[1] < 0.5 * e0[1]


def test_no_valid_depth_or_all_tool_adds_and_moves_nothing(rigid, caplog):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    before = _scene_tensors(m)
    f = frames[1]
    for depth, mask in ((np.zeros_like(f.depth_left), f.mask_left), (f.depth_left, np.zeros_like(f.mask_left))):
        with caplog.at_level(logging.WARNING, logger="t2m.mapping.mapper"):
            r = m.process(1, f.left, depth, mask, _perturb(f.T_w_c), True, _corr(frames[0], f))
        assert r.status == "skipped" and r.n_added == 0 and r.iterations == 0
        assert np.array_equal(r.T_w_c, _perturb(f.T_w_c))
        assert _same(before, _scene_tensors(m))
    assert "nothing added" in caplog.text


def test_nan_loss_stops_the_frame_and_keeps_the_previous_state(rigid, caplog, monkeypatch):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    before = _scene_tensors(m)
    n0 = len(m.gaussians)
    calls = {"n": 0}
    real = losses.masked_l1

    def flaky(*a):
        calls["n"] += 1
        out = real(*a)
        return out * float("nan") if calls["n"] == 7 else out

    monkeypatch.setattr(losses, "masked_l1", flaky)
    f = frames[1]
    T_init = _perturb(f.T_w_c)
    with caplog.at_level(logging.WARNING, logger="t2m.mapping.mapper"):
        r = m.process(1, f.left, f.depth_left, f.mask_left, T_init, True, _corr(frames[0], f))
    assert r.status == "nan" and "non-finite loss" in caplog.text
    assert np.array_equal(r.T_w_c, T_init)
    assert len(m.gaussians) == n0 and _same(before, _scene_tensors(m))


def test_ablation_switches(rigid):
    sc, frames, state, _ = rigid
    f = frames[2]
    T_init = _perturb(f.T_w_c)
    args = (2, f.left, f.depth_left, f.mask_left, T_init)
    r = _mapper(sc, state, no_pose_opt=True).process(*args, True, _corr(frames[0], f))
    assert not r.pose_optimised and np.array_equal(r.T_w_c, T_init)
    r = _mapper(sc, state, no_gating=True).process(*args, False, _corr(frames[0], f))
    assert r.pose_optimised and not np.array_equal(r.T_w_c, T_init)
    m = Mapper(sc.K, W, H, _cfg(no_deformation=True, iterations_first=5))
    r0 = m.process(0, frames[0].left, frames[0].depth_left, frames[0].mask_left, frames[0].T_w_c, False)
    r = m.process(*args, False, _corr(frames[0], f))
    assert r0.n_anchors == 0 and r.n_anchors == 0 and r.n_track_anchors == 0
    assert int(m.deformation.translation.numel()) == 0


def _plane_frame(z=0.08):
    K = np.array([[100.0, 0, (W - 1) / 2], [0, 100.0, (H - 1) / 2], [0, 0, 1]])
    rng = np.random.default_rng(0)
    image = rng.uniform(0.2, 0.8, (H, W, 3)).astype(np.float32)
    depth = np.full((H, W), z, np.float32)
    return K, image, depth


def test_track_anchored_init_moves_gaussians_by_interpolated_anchor_displacement():
    K, image, depth = _plane_frame()
    m = Mapper(K, W, H, _cfg(iterations_first=0, iterations=0, pose_iterations=0, add_alpha=1e-6, add_error=0.0,
                            refine_coarse=0.0))
    m.process(0, image, depth, None, np.eye(4), False)
    canon = m.gaussians.means.clone()
    ys, xs = np.mgrid[0:H:2, 0:W - 2:2]  # dense enough that every anchor has tracks within track_radius
    prev = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    cur = prev + np.array([2.0, 0.0])  # every tracked point slid 2 px at z = 0.08: ΔP = (1.6 mm, 0, 0)
    r = m.process(1, image, depth, None, np.eye(4), False, (prev, cur, None))
    assert r.n_track_anchors == r.n_anchors
    dP = np.array([2.0 * 0.08 / 100.0, 0.0, 0.0])
    np.testing.assert_allclose(m.deformation.translation.numpy(), np.tile(dP, (r.n_anchors, 1)), atol=1e-7)
    means_d, _ = m.deformation.deform(m.gaussians.means, m.gaussians.quats)
    np.testing.assert_allclose((means_d - canon).numpy(), np.tile(dP, (len(canon), 1)), atol=1e-7)
    # zero initialisation leaves the deformation at the identity
    z = Mapper(K, W, H, _cfg(iterations_first=0, iterations=0, pose_iterations=0, add_alpha=1e-6, add_error=0.0,
                             deform_init="zero"))
    z.process(0, image, depth, None, np.eye(4), False)
    z.process(1, image, depth, None, np.eye(4), False, (prev, cur, None))
    assert float(z.deformation.translation.abs().max()) == 0.0


def test_state_dict_resume_and_ply_arrays(rigid):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    m2 = Mapper(sc.K, W, H, Config())
    m2.load_state_dict(m.state_dict())
    a, b = m.render(frames[0].T_w_c), m2.render(frames[0].T_w_c)
    np.testing.assert_array_equal(a["rgb"], b["rgb"])
    arr = m.gaussian_arrays()
    n = len(m.gaussians)
    assert arr["means"].shape == (n, 3) and arr["quats_wxyz"].shape == (n, 4) and arr["f_dc"].shape == (n, 3)
    assert arr["opacity_logits"].shape == (n,) and arr["log_scales"].shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(arr["quats_wxyz"], axis=1), 1.0, atol=1e-6)
    with pytest.raises(InputError):
        Mapper(sc.K * 2, W, H).load_state_dict(state)


def test_previous_frame_record_keeps_the_checkpoint_dict(rigid):
    sc, frames, state, _ = rigid
    prev = state["prev"]  # the checkpoint format: a plain dict of numpy arrays
    assert isinstance(prev, dict) and sorted(prev) == ["T_w_c", "depth", "mask"]
    assert np.array_equal(prev["T_w_c"], frames[0].T_w_c) and prev["mask"].dtype == bool
    m = _mapper(sc, state)
    assert isinstance(m._prev, PrevFrame) and np.array_equal(m._prev.depth, prev["depth"])
    again = m.state_dict()["prev"]
    assert sorted(again) == sorted(prev) and all(np.array_equal(again[k], prev[k]) for k in prev)
    assert again["depth"] is not m._prev.depth  # copies, not the live record
    f = frames[1]
    T_init = _perturb(f.T_w_c)
    r = m.process(1, f.left, f.depth_left, f.mask_left, T_init, True, _corr(frames[0], f))
    assert np.array_equal(m._prev.T_w_c, r.T_w_c) and m._prev.T_w_c is not r.T_w_c
    r = m.process(2, f.left, np.zeros_like(f.depth_left), f.mask_left, T_init, True)  # skipped: pose = init
    assert r.status == "skipped" and np.array_equal(m._prev.T_w_c, T_init) and m.n_frames == 3


def test_bounded_gaussian_count_and_orphan_anchors(rigid):
    sc, frames, state, r0 = rigid
    m = _mapper(sc, state, max_gaussians=r0.n_gaussians - 200)
    f = frames[3]
    r = m.process(3, f.left, f.depth_left, f.mask_left, f.T_w_c, False)
    assert r.n_gaussians <= r0.n_gaussians - 200 and r.n_pruned >= 200
    used = np.unique(m.deformation.nbr_idx.numpy())
    assert len(used) == m.deformation.n_anchors  # anchors no Gaussian uses are dropped


def test_added_gaussians_and_anchors_leave_the_others_deformation_unchanged(rigid):
    """New anchors bind only the new Gaussians: re-binding all changed the old ones' deformed centres at once."""
    from t2m.mapping.gaussians import PARAM_NAMES

    sc, frames, state, _ = rigid
    m = _mapper(sc, state, anchor_subsample=4)
    d, g = m.deformation, m.gaussians
    with torch.no_grad():  # a non-uniform anchor field, as after a few frames of tracking
        d.translation += torch.as_tensor(np.random.default_rng(0).normal(0, 2e-3, d.translation.shape),
                                         dtype=d.translation.dtype)
        before, _ = m._deformed()
    n0, a0 = len(g), d.n_anchors
    pick = np.arange(0, n0, 7)
    params = {name: getattr(g, name).detach()[pick].cpu().numpy().copy() for name in PARAM_NAMES}
    params["means"] = params["means"] + 1e-3  # observed (deformed) centres 1 mm off existing ones
    assert m._add(params, frame=1) == len(pick)
    assert d.n_anchors > a0 and len(g) == n0 + len(pick)
    with torch.no_grad():
        after, _ = m._deformed()
    assert torch.equal(after[:n0], before)
    assert (d.nbr_idx[:n0] < a0).all() and (d.nbr_idx[n0:] >= a0).any()  # the new anchors serve the new ones


def test_bad_inputs(rigid):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    f = frames[1]
    with pytest.raises(InputError, match="image"):
        m.process(1, f.left[:, :10], f.depth_left, f.mask_left, f.T_w_c, False)
    with pytest.raises(InputError, match="depth"):
        m.process(1, f.left, f.depth_left[None], f.mask_left, f.T_w_c, False)
    with pytest.raises(InputError, match="mask"):
        m.process(1, f.left, f.depth_left, f.mask_left.astype(np.uint8), f.T_w_c, False)
    with pytest.raises(InputError):
        m.process(1, f.left, f.depth_left, f.mask_left, np.full((4, 4), np.nan), False)
    with pytest.raises(InputError, match="correspondences"):
        m.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False, (np.zeros((3, 2)), np.zeros((4, 2))))
    with pytest.raises(InputError):
        Mapper(np.eye(3) * 0, W, H)


def test_cli_map_stage(tmp_path, capsys):
    from t2m.cli.main import main

    seq, ws = tmp_path / "seq", tmp_path / "ws"
    assert main(["synth", str(seq), "--frames", "4", "--size", "160x128", "--deform", "tool", "--motion", "moving",
                 "--pngs", "-q"]) == 0
    assert main(["map", str(ws), "-q"]) == 2  # no workspace yet: one-line error
    assert main(["odometry", str(seq), "--out", str(ws), "-q"]) == 0
    assert main(["map", str(ws), "-q", "--set", "mapping.iterations_first=20", "--iterations", "3"]) == 0
    from t2m.io.trajectory import read_tum

    ts, T = read_tum(ws / "trajectory.tum")
    assert len(ts) == 4 and (ws / "renders" / "000003.png").is_file() and (ws / "mapping.json").is_file()
    t_odo, T_odo = read_tum(ws / "odometry.tum")
    np.testing.assert_allclose(T[0], T_odo[0], atol=1e-9)  # the first frame is the map's reference
    (ws / "odometry.tum").unlink()
    assert main(["map", str(ws), "-q"]) == 2
    assert "odometry.tum" in capsys.readouterr().err


def test_align_pose_refines_a_held_out_view_and_leaves_the_map(rigid):
    sc, frames, state, _ = rigid
    m = _mapper(sc, state)
    g = m.gaussians
    before, seen, visits = _scene_tensors(m), g.last_seen.clone(), g.visits.clone()
    f = frames[1]  # not mapped: a held-out view of the frame-0 map
    T_init = _perturb(f.T_w_c)
    T = m.align_pose(f.left, f.mask_left, T_init, 60)
    e0, e1 = pose_distance(T_init, f.T_w_c), pose_distance(T, f.T_w_c)
    assert e1[0] < 0.5 * e0[0] and e1[1] < 0.5 * e0[1]
    assert _same(before, _scene_tensors(m)) and torch.equal(g.last_seen, seen) and torch.equal(g.visits, visits)
    assert np.array_equal(m.align_pose(f.left, None, T_init, 0), T_init)
    for bad, what in (((f.left, f.mask_left, T_init, -1), "steps"), ((f.left[:10], f.mask_left, T_init, 5), "image")):
        with pytest.raises(InputError, match=f"Mapper.align_pose: {what}"):
            m.align_pose(*bad)


def test_rendering_only_the_loss_pixels_changes_nothing(monkeypatch):
    """The optimisation renders only the pixels a loss sees (rasterizer ``pixel_mask``): on a scene with a
    tool (its pixels outside the masks), three frames with the pose optimised give bit for bit the map,
    the poses and the PSNR of renders of the whole image."""
    import t2m.mapping.mapper as mapper_mod
    sc = SyntheticScene(SynthConfig(frames=3, width=W, height=H, deform="tool", motion="moving", seed=2))
    frames = [sc.render(t, tracks=True) for t in range(3)]
    assert not frames[1].mask_left.all()

    def run():
        m = Mapper(sc.K, W, H, _cfg(iterations_first=30))
        out = [m.process(0, frames[0].left, frames[0].depth_left, frames[0].mask_left, frames[0].T_w_c, False)]
        for t in (1, 2):
            out.append(m.process(t, frames[t].left, frames[t].depth_left, frames[t].mask_left,
                                 _perturb(frames[t].T_w_c, seed=t), True, _corr(frames[t - 1], frames[t])))
        return out, _scene_tensors(m)

    masked_calls = []
    real = mapper_mod.rasterize

    def spy(*a, pixel_mask=None, **kw):
        masked_calls.append(pixel_mask is not None and not bool(pixel_mask.all()))
        return real(*a, pixel_mask=pixel_mask, **kw)

    monkeypatch.setattr(mapper_mod, "rasterize", spy)
    with_mask, scene_a = run()
    assert sum(masked_calls) > 30  # the optimisation's renders did skip pixels
    monkeypatch.setattr(mapper_mod, "rasterize", lambda *a, pixel_mask=None, **kw: real(*a, **kw))
    whole, scene_b = run()
    assert _same(scene_a, scene_b)
    for a, b in zip(with_mask, whole):
        assert np.array_equal(a.T_w_c, b.T_w_c) and a.psnr == b.psnr and a.iterations == b.iterations


def test_tracking_on_the_map_recovers_a_perturbed_pose_and_refuses_a_wrong_one(rigid, tmp_path):
    from types import SimpleNamespace

    from t2m.pipeline import MappingStage

    sc, frames, state, r0 = rigid
    stage = MappingStage(tmp_path, sc.K, (W, H), Config())
    stage.mapper = _mapper(sc, state)
    f = frames[1]
    view = SimpleNamespace(left=f.left, mask=f.mask_left)
    T_init = _perturb(f.T_w_c)
    T, before, after = stage.track(view, T_init, 60, float(r0.psnr), 3.0)
    assert T is not None and after > before
    e0, e1 = pose_distance(T_init, f.T_w_c), pose_distance(T, f.T_w_c)
    assert e1[0] < 0.5 * e0[0] and e1[1] < 0.5 * e0[1]
    # a start far from the view: the alignment does not reach it, and the test says so
    T_far, _, after_far = stage.track(view, _perturb(f.T_w_c, seed=1, trans=8e-3, rot_deg=8.0), 60,
                                      float(r0.psnr), 3.0)
    assert T_far is None and after_far < float(r0.psnr) - 3.0
    assert stage.track(view, T_init, 0, float(r0.psnr), 3.0)[0] is None  # switched off
