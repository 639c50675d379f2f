"""The mapper's real-tissue options (issue 17): convergence stop, exposure, specular mask, depth-hole fill,
error-driven growth, on a small synthetic scene (160×128)."""

import numpy as np
import pytest
import torch

from t2m.config import MappingConfig, SynthConfig
from t2m.mapping import losses
from t2m.mapping.mapper import Mapper, _coarse_targets, _converged, _scene_loss, lr_boost_factor
from t2m.synthetic import SyntheticScene

W, H = 160, 128


def _cfg(**kw):
    base = dict(iterations_first=60, iterations=10, pose_iterations=5)
    base.update(kw)
    return MappingConfig(**base)


@pytest.fixture(scope="module")
def scene():
    sc = SyntheticScene(SynthConfig(frames=3, width=W, height=H, deform="none", motion="moving"))
    return sc, [sc.render(t, tracks=True) for t in range(3)]


def _first(sc, f, **kw):
    m = Mapper(sc.K, W, H, _cfg(**kw))
    return m, m.process(0, f.left, f.depth_left, f.mask_left, f.T_w_c, False)


def test_converged_rule():
    h: list[float] = []
    # a loss that halves every step never converges at rtol 0.1; a flat one does after two windows
    assert not any(_converged(h, 2.0 ** -i, 3, 0.1) for i in range(12))
    h = []
    assert [_converged(h, 1.0, 3, 0.1) for _ in range(6)] == [False] * 5 + [True]


def test_plateau_rule_watches_the_scene_not_the_pose_terms(scene):
    """The plateau rule judges the map's fit: a large, nearly constant L_trk (on real footage 95–98 % of
    the total) must not stop a frame whose photometric term still falls, nor keep one going that has
    converged while the pose term still moves."""
    sc, _ = scene
    m = Mapper(sc.K, W, H, _cfg(converge_window=3, converge_rtol=0.01))

    def run(seq):
        h: list[float] = []
        return [m._converged_now({**t, "total": sum(t.values())}, h, 3, None, i + 1) for i, t in enumerate(seq)]

    falling = [{"color": 2.0 ** -i, "depth": 0.1 * 2.0 ** -i, "rigid": 0.01, "trk": 100.0, "pose_prior": 0.0}
               for i in range(12)]
    assert not any(run(falling))  # on the total (100.x, flat to 1e-3) this stopped after two windows
    flat = [{"color": 1.0, "iso": 0.5, "trk": 50.0 / (i + 1), "pose_prior": 1.0 / (i + 1)} for i in range(6)]
    assert run(flat) == [False] * 5 + [True]
    assert _scene_loss({"color": 1.0, "rigid": 0.5, "exposure": 0.25, "trk": 9.0, "pose_prior": 3.0,
                        "total": 13.75}) == 1.75


def test_convergence_stop_bounds_the_iterations(scene):
    sc, frames = scene
    f = frames[1]
    runs = {}
    for name, kw in (("capped", dict(converge_window=0)), ("early", dict(converge_window=5, converge_rtol=0.9)),
                     ("loose", dict(converge_window=5, converge_rtol=1e-4))):
        m, r0 = _first(sc, frames[0], iterations_first=30, iterations=40, converge_floor=0, **kw)
        assert r0.iterations == 30  # the seeding frame runs all its iterations_first whatever the window
        runs[name] = m.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False).iterations
    assert runs["capped"] == 40
    assert runs["early"] == 10  # two windows, then the (huge) tolerance says converged
    assert 10 <= runs["loose"] <= 40


def test_lr_boost_schedule():
    assert lr_boost_factor(0, 100, 16.0, 1.5) == 16.0
    assert lr_boost_factor(75, 100, 16.0, 1.5) == pytest.approx(4.0)  # halfway (in log) through 150 steps
    assert lr_boost_factor(100, 100, 16.0, 1.5) == pytest.approx(16.0 ** (1 / 3))
    assert lr_boost_factor(150, 100, 16.0, 1.5) == 1.0 and lr_boost_factor(400, 100, 16.0, 1.5) == 1.0
    assert lr_boost_factor(0, 100, 1.0, 1.5) == 1.0 and lr_boost_factor(0, 100, 0.5, 1.5) == 1.0
    assert lr_boost_factor(0, 0, 16.0, 1.5) == 16.0  # no division by a zero cap


def test_lr_boost_speeds_up_the_fit_and_sets_the_rates(scene, monkeypatch):
    """lr_boost: the scene's Adam rates follow lr_boost_factor from lr_boost on the first frame and from
    (photometric term / the first frame's final one) ** lr_boost_power on a later one (the deformation's and
    the pose's rates are not boosted), and a first frame mapped for few steps fits its view better with it."""
    sc, frames = scene
    seen: list[dict[str, float]] = []
    step = torch.optim.Adam.step

    def spy(self, *a, **k):
        seen.append({gr["name"]: gr["lr"] for gr in self.param_groups})
        return step(self, *a, **k)

    monkeypatch.setattr(torch.optim.Adam, "step", spy)
    m, boosted = _first(sc, frames[0], iterations_first=20, lr_boost=16.0, lr_boost_span=1.0, lr_boost_power=2.0)
    cfg = m.cfg
    assert len(seen) == 20
    assert seen[0]["f_dc"] == pytest.approx(16 * cfg.lr_f_dc) and seen[0]["means"] == pytest.approx(16 * cfg.lr_means)
    assert seen[10]["log_scales"] == pytest.approx(4 * cfg.lr_scales)
    state = m.state_dict()

    def later(image):
        seen.clear()
        m.load_state_dict(state)
        f = frames[1]
        m.process(1, image, f.depth_left, f.mask_left, f.T_w_c, True)
        assert "opacity_logits" not in seen[0] and len(seen[0]) == 1  # pose-only steps: delta_xi alone, unboosted
        joint = [s for s in seen if "opacity_logits" in s][0]
        assert joint["translation"] == cfg.lr_translation and joint["delta_xi"] == cfg.lr_pose_joint
        return joint["opacity_logits"] / cfg.lr_opacity

    explained = later(frames[1].left)  # the next frame of a slow synthetic camera: close to the first's fit
    far = later((frames[1].left * 0.4).astype(np.float32))  # a frame the map explains badly
    assert 1.0 <= explained < 3.0 and far > 2 * explained and far <= 16.0
    m, _ = _first(sc, frames[0], iterations_first=5, lr_boost=16.0, lr_boost_power=2.0, exposure=True)
    seen.clear()
    f = frames[1]
    m.process(1, (f.left * 0.4).astype(np.float32), f.depth_left, f.mask_left, f.T_w_c, False)
    # exposure on: the colours are not boosted (the exposure explains the darkening), the rest is
    assert seen[0]["f_dc"] == cfg.lr_f_dc and seen[0]["opacity_logits"] > 2 * cfg.lr_opacity
    monkeypatch.setattr(torch.optim.Adam, "step", step)
    _, plain = _first(sc, frames[0], iterations_first=20, lr_boost=1.0)
    assert boosted.psnr > plain.psnr + 0.5


def test_floor_stop_ends_a_frame_explained_as_well_as_the_first(scene):
    """converge_floor: a later frame stops after converge_min steps once its photometric term is at most
    floor x the first frame's final one; the floor travels with the state (a resumed run stops alike)."""
    sc, frames = scene
    m, r0 = _first(sc, frames[0], iterations=40, converge_window=0, converge_floor=1e6, converge_min=3)
    assert r0.iterations == 60  # the first frame never stops on the floor (it sets it)
    assert m._color_floor == pytest.approx(r0.losses["color"])
    state = m.state_dict()
    f = frames[1]
    r1 = m.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False)
    assert r1.iterations == 3  # a huge floor: stopped at converge_min
    m2 = Mapper(sc.K, W, H, _cfg(iterations=40, converge_window=0, converge_floor=1e6, converge_min=3))
    m2.load_state_dict(state)
    assert m2.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False).iterations == 3
    m3 = Mapper(sc.K, W, H, _cfg(iterations=40, converge_window=0, converge_floor=1e-6, converge_min=3))
    m3.load_state_dict(state)
    assert m3.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False).iterations == 40  # never reached
    m4 = Mapper(sc.K, W, H, _cfg(iterations=40, converge_window=0, converge_floor=0.0, converge_min=3))
    m4.load_state_dict(state)
    assert m4.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False).iterations == 40  # off


def test_apply_exposure_identity_and_gain():
    rgb = torch.rand(4, 5, 3)
    assert torch.equal(losses.apply_exposure(rgb, torch.zeros(2, 3)), rgb)
    e = torch.tensor([[np.log(0.5)] * 3, [0.1] * 3], dtype=torch.float32)
    assert torch.allclose(losses.apply_exposure(rgb, e), rgb * 0.5 + 0.1)


def test_exposure_absorbs_a_darker_frame(scene):
    sc, frames = scene
    f0, f1 = frames[0], frames[1]
    dark = (f1.left * 0.8).astype(np.float32)
    res = {}
    for on in (False, True):
        m, _ = _first(sc, f0, exposure=on, iterations=30)
        r = m.process(1, dark, f1.depth_left, f1.mask_left, f1.T_w_c, False)
        res[on] = (m, r)
    m_on, _ = res[True]
    # the fitted affine darkens the map's colours by about the frame's 0.8 (regularised towards identity)
    e = m_on._exposure
    mean_colour = f0.left[f0.mask_left].mean(0)
    scaled = (torch.as_tensor(mean_colour, dtype=torch.float32) * torch.exp(e[0]) + e[1]) / torch.as_tensor(
        mean_colour, dtype=torch.float32)
    assert float(scaled.min()) > 0.75 and float(scaled.max()) < 0.95
    # the map keeps the reference brightness: its render of frame 1 is closer to the undarkened image
    err = {on: float(np.abs(m.render(f1.T_w_c)["rgb"][f1.mask_left] - f1.left[f1.mask_left]).mean())
           for on, (m, _) in res.items()}
    assert err[True] < err[False]
    assert "exposure" in res[True][1].losses and "exposure" not in res[False][1].losses


def test_specular_pixels_leave_the_losses(scene):
    sc, frames = scene
    f = frames[0]
    img = f.left.copy()
    img[40:60, 60:90] = 0.97  # a white highlight
    m = Mapper(sc.K, W, H, _cfg(specular=True, seed_fill_px=0))
    r_on = m.process(0, img, f.depth_left, f.mask_left, f.T_w_c, False)
    m_off = Mapper(sc.K, W, H, _cfg(seed_fill_px=0))
    r_off = m_off.process(0, img, f.depth_left, f.mask_left, f.T_w_c, False)
    # without depth fill the highlight (grown 2 px) is not seeded: fewer Gaussians, by about its area / 9
    area = 24 * 34
    assert r_off.n_added - r_on.n_added == pytest.approx(area / 9, rel=0.15)
    # with the fill it is seeded (at the neighbours' depth), but still out of the photometric loss
    m_fill = Mapper(sc.K, W, H, _cfg(specular=True, seed_fill_px=20))
    r_fill = m_fill.process(0, img, f.depth_left, f.mask_left, f.T_w_c, False)
    assert r_fill.n_added == pytest.approx(r_off.n_added, rel=0.02)


def test_seed_fill_closes_depth_holes(scene):
    sc, frames = scene
    f = frames[0]
    depth = f.depth_left.copy()
    holes = np.zeros_like(f.mask_left)
    for r in range(20, 110, 24):
        for c in range(20, 150, 24):
            holes[r:r + 9, c:c + 9] = True  # SGBM-like holes, 9 px wide
    holes &= f.mask_left
    depth[holes] = 0.0
    added, alpha = {}, {}
    for px in (0, 6):
        m = Mapper(sc.K, W, H, _cfg(seed_fill_px=px, iterations_first=0))
        added[px] = m.process(0, f.left, depth, f.mask_left, f.T_w_c, False).n_added
        alpha[px] = float(m.render(f.T_w_c)["alpha"][holes].mean())
    # the fill seeds the holes' pixels of the stride-3 grid (4 px from their edge at most: all within 6 px)
    grid = np.zeros_like(holes)
    grid[::3, ::3] = True
    assert added[6] - added[0] == int((holes & grid).sum())
    assert alpha[6] > alpha[0] + 0.1  # before any optimisation closes them by growing the neighbours


def test_error_driven_growth_adds_where_the_colour_is_off(scene):
    sc, frames = scene
    f0, f1 = frames[0], frames[1]
    changed = f1.left.copy()
    changed[30:70, 40:100] = changed[30:70, 40:100][:, ::-1]  # new detail where the map is opaque
    added = {}
    for thr in (0.0, 0.1):
        m, _ = _first(sc, f0, add_error=thr)
        added[thr] = m.process(1, changed, f1.depth_left, f1.mask_left, f1.T_w_c, False).n_added
    assert added[0.1] > added[0.0] + 50


def test_coarse_targets_average_blocks_and_halve_the_camera(scene):
    """_coarse_targets: colour = 2x2 block mean, masks = all four pixels, depth = their mean; and its K
    (f / 2, (c - 0.5) / 2) renders the map as the block mean of the full-size render (a K with c / 2, off by a
    quarter pixel, does visibly worse)."""
    sc, frames = scene
    m, _ = _first(sc, frames[0], iterations_first=30)
    f = frames[1]
    tg = m._targets(_frame(m, 1, f))
    tg.color_mask[5, 7] = False  # one masked pixel takes its block out
    c = _coarse_targets(tg, m._K_t)
    Kc, w, h = c.level
    assert (w, h) == (W // 2, H // 2) and c.image.shape == (H // 2, W // 2, 3)
    assert torch.allclose(c.image[3, 10], tg.image[6:8, 20:22].reshape(4, 3).mean(0))
    assert not c.color_mask[2, 3] and c.color_mask[2, 4] == tg.color_mask[4:6, 8:10].all()
    ok = c.depth_mask
    assert ok.any() and torch.allclose(c.depth[ok], tg.depth.reshape(H // 2, 2, W // 2, 2).mean((1, 3))[ok])
    assert float(Kc[0, 0]) == pytest.approx(float(m._K_t[0, 0]) / 2)
    assert float(Kc[0, 2]) == pytest.approx((float(m._K_t[0, 2]) - 0.5) / 2)
    T = tg.T_c_w_init
    with torch.no_grad():
        full = m._render(T).rgb.reshape(H // 2, 2, W // 2, 2, 3).mean((1, 3))
        err = (m._render(T, level=c.level).rgb - full).abs().mean()
        K_bad = Kc.clone()
        K_bad[:2, 2] = m._K_t[:2, 2] / 2
        err_bad = (m._render(T, level=(K_bad, w, h)).rgb - full).abs().mean()
    assert err < 0.75 * err_bad  # measured 0.0080 vs 0.0127


def _frame(m, t, f):
    from t2m.mapping.mapper import _Frame
    valid = f.mask_left & (f.depth_left > 0)
    return _Frame(t, f.left.astype(np.float32), f.depth_left.astype(np.float32), f.mask_left, valid, f.mask_left,
                  f.T_w_c, 0.0)


def test_coarse_iterations_come_first_and_the_convergence_rules_count_full_size_ones(scene, monkeypatch):
    """coarse_iterations(_first): a frame's first steps render at half size; the plateau and floor rules
    judge the full-size steps after them; the seeding frame ends on a full-size step; off = all full size."""
    sc, frames = scene
    sizes: list[tuple[int, int]] = []
    render = Mapper._render

    def spy(self, T_c_w, means=None, quats=None, level=None, pixels=None):
        sizes.append((self.width, self.height) if level is None else level[1:])
        return render(self, T_c_w, means, quats, level, pixels)

    monkeypatch.setattr(Mapper, "_render", spy)
    m, r0 = _first(sc, frames[0], iterations_first=8, coarse_iterations_first=100, coarse_iterations=4,
                   iterations=40, converge_window=0, converge_floor=1e6, converge_min=3, coarse_ratio=0.0,
                   coarse_min_side=32)
    assert r0.iterations == 8 and sizes.count((W // 2, H // 2)) == 7  # 7 coarse steps, the last full size
    assert m._color_floor == pytest.approx(r0.losses["color"])  # the floor is a full-size term
    state = m.state_dict()
    sizes.clear()
    f = frames[1]
    r1 = m.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False)
    assert r1.iterations == 4 + 3  # 4 coarse, then converge_min full-size ones on the (huge) floor
    assert sizes.count((W // 2, H // 2)) == 4

    def coarse_steps(image, ratio, side=32):
        m2 = Mapper(sc.K, W, H, _cfg(coarse_iterations=4, iterations=40, converge_window=0, converge_floor=1e6,
                                     converge_min=3, coarse_ratio=ratio, coarse_min_side=side))
        m2.load_state_dict(state)
        sizes.clear()
        m2.process(1, image, f.depth_left, f.mask_left, f.T_w_c, False)
        return sizes.count((W // 2, H // 2))

    # coarse_ratio: the next frame of a slow camera starts nearly explained (no coarse steps at 2), a
    # darkened one does not
    assert coarse_steps(f.left, 2.0) == 0
    assert coarse_steps((f.left * 0.4).astype(np.float32), 2.0) == 4
    assert coarse_steps((f.left * 0.4).astype(np.float32), 2.0, side=H + 1) == 0  # coarse_min_side
    m2, r0 = _first(sc, frames[0], iterations_first=8, iterations=40, converge_window=0, converge_floor=1e6,
                    converge_min=3)
    sizes.clear()
    assert m2.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False).iterations == 3
    assert (W // 2, H // 2) not in sizes


def test_visit_weighting_on_the_update_holds_well_seen_gaussians(scene):
    """mapping.freeze_*: with freeze_on=update a Gaussian's step is scaled by its weight 1 − sigmoid(slope
    (visits − centre)), so a well-seen one keeps its centre (freeze_params=means: its appearance stays free;
    all: held too). With freeze_on=gradient (the predecessor's hooks) the same small weight does nothing:
    Adam's per-element normalisation cancels a factor constant over the frame's steps."""
    sc, frames = scene
    f = frames[1]

    def moved(**kw):
        m, _ = _first(sc, frames[0], iterations_first=30, iterations=10, converge_window=0, converge_floor=0,
                      freeze_slope=1.0, refine_coarse=0.0, prune_opacity=0.0, **kw)  # no row is removed
        g = m.gaussians
        seen = (g.visits == 30).clone()  # visible in every step of frame 0
        means, colours = g.means.detach().clone(), g.f_dc.detach().clone()
        m.process(1, f.left, f.depth_left, f.mask_left, f.T_w_c, False)
        n = len(seen)
        assert int(seen.sum()) > 100 and len(g) >= n
        return (float((g.means[:n][seen] - means[seen]).abs().max()),
                float((g.f_dc[:n][seen] - colours[seen]).abs().max()))

    free_m, free_c = moved(freeze_visits=1e6)  # weight 1
    # centre 20: weight 1 − sigmoid(10) = 4.5e-5 for 30 visits, not 0 in float32
    held_m, held_c = moved(freeze_visits=20.0, freeze_on="update", freeze_params="means")
    all_m, all_c = moved(freeze_visits=20.0, freeze_on="update", freeze_params="all")
    grad_m, _ = moved(freeze_visits=20.0, freeze_on="gradient", freeze_params="all")
    assert free_m > 1e-5 and free_c > 1e-3
    assert held_m < 1e-3 * free_m and held_c > 0.3 * free_c
    assert all_m < 1e-3 * free_m and all_c < 1e-3 * free_c
    assert grad_m > 0.3 * free_m  # the weight cancelled: the predecessor's weighting is a switch, not a weight
