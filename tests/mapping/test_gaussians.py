"""Gaussian model: SH DC colour, seeding from RGB-D, growth and pruning bookkeeping."""

import numpy as np
import pytest
import torch

from t2m.errors import InputError
from t2m.mapping.gaussians import SH_C0, GaussianModel, knn_mean_distance, rgb_to_sh, sh_to_rgb


def _plane(H=24, W=32, z=0.1, f=40.0):
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    depth = np.full((H, W), z, np.float32)
    rng = np.random.default_rng(0)
    image = rng.uniform(0, 1, (H, W, 3)).astype(np.float32)
    return K, depth, image


def test_sh_dc_round_trip():
    assert SH_C0 == 0.28209479177387814
    rgb = np.array([0.0, 0.5, 1.0])
    np.testing.assert_allclose(sh_to_rgb(rgb_to_sh(rgb)), rgb, atol=1e-15)
    assert sh_to_rgb(0.0) == 0.5


def test_seed_one_per_stride_pixel_on_tissue_with_depth():
    K, depth, image = _plane()
    mask = np.ones(depth.shape, bool)
    mask[:, :8] = False  # tool
    depth[0, 8] = 0.0  # invalid
    g = GaussianModel()
    p = g.candidates_from_rgbd(image, depth, mask & (depth > 0), K, np.eye(4), 2, opacity=0.8)
    want = sum(1 for r in range(0, 24, 2) for c in range(0, 32, 2) if c >= 8 and not (r == 0 and c == 8))
    assert len(p["means"]) == want
    uv = p["means"][:, :2] / p["means"][:, 2:] * 40.0 + K[:2, 2]
    assert (np.allclose(uv, np.rint(uv), atol=1e-9) and (np.rint(uv) % 2 == 0).all()
            and np.allclose(p["means"][:, 2], 0.1))
    # colours are the image's, as SH DC
    r, c = int(round(uv[0, 1])), int(round(uv[0, 0]))
    np.testing.assert_allclose(sh_to_rgb(p["f_dc"][0]), image[r, c], atol=1e-6)
    # isotropic scale: scale_factor 1 x the 3-NN distance of a square grid (spacing 2 px at 0.1 m)
    p1 = g.candidates_from_rgbd(image, depth, mask, K, np.eye(4), 2, opacity=0.8, scale_factor=1.0)
    spacing = 2 * 0.1 / 40.0
    assert np.allclose(np.exp(p1["log_scales"][60]), spacing, rtol=1e-6)
    assert abs(1 / (1 + np.exp(-p1["opacity_logits"][0])) - 0.8) < 1e-9
    # a world pose moves the points
    T = np.eye(4)
    T[:3, 3] = [1.0, 2.0, 3.0]
    p2 = g.candidates_from_rgbd(image, depth, mask, K, T, 2, opacity=0.8)
    np.testing.assert_allclose(p2["means"] - p1["means"], np.tile([1.0, 2.0, 3.0], (len(p1["means"]), 1)))


def test_per_pixel_opacity_and_its_bounds():
    """mapping.add_fill passes an (H, W) opacity: each candidate takes its own pixel's."""
    K, depth, image = _plane()
    mask = np.ones(depth.shape, bool)
    o = np.full(depth.shape, 0.8)
    o[:, 16:] = 0.8 * (1 - 0.85)  # the right half rendered at alpha 0.85: fill the missing 15 %
    p = GaussianModel().candidates_from_rgbd(image, depth, mask, K, np.eye(4), 2, opacity=o)
    got = 1 / (1 + np.exp(-p["opacity_logits"]))
    u = p["means"][:, 0] / p["means"][:, 2] * 40.0 + K[0, 2]
    np.testing.assert_allclose(got, np.where(np.rint(u) >= 16, 0.12, 0.8), rtol=1e-9)
    o[0, 0] = 1.0
    with pytest.raises(InputError, match="opacity"):
        GaussianModel().candidates_from_rgbd(image, depth, mask, K, np.eye(4), 2, opacity=o)


def test_knn_mean_distance_against_brute_force():
    rng = np.random.default_rng(1)
    P = rng.normal(size=(50, 3))
    O = rng.normal(size=(30, 3))
    ref = np.concatenate([P, O])
    d2 = ((P[:, None] - ref[None]) ** 2).sum(-1)
    want = np.sqrt(np.sort(d2, 1)[:, 1:4].mean(1))
    np.testing.assert_allclose(knn_mean_distance(P, 3, O), want, rtol=1e-9)


def test_append_keep_and_state_dict():
    K, depth, image = _plane()
    g = GaussianModel()
    p = g.candidates_from_rgbd(image, depth, np.ones(depth.shape, bool), K, np.eye(4), 4, opacity=0.5)
    n = g.append(p, frame=3)
    assert len(g) == n and int(g.last_seen[0]) == 3 and int(g.visits.sum()) == 0
    keep = torch.arange(n) % 2 == 0
    g.keep(keep)
    assert len(g) == (n + 1) // 2 and g.f_dc.shape == (len(g), 3)
    h = GaussianModel()
    h.load_state_dict(g.state_dict())
    assert torch.equal(h.means, g.means) and torch.equal(h.last_seen, g.last_seen)
    assert torch.allclose(g.colors(), sh_to_rgb(g.f_dc).clamp(0, 1))


def test_prune_mask_drops_transparent_then_longest_unseen():
    g = GaussianModel()
    n = 6
    g.append({"means": np.zeros((n, 3)), "quats": np.tile([1.0, 0, 0, 0], (n, 1)), "log_scales": np.zeros((n, 3)),
              "opacity_logits": np.array([-9.0, 0.0, 0.0, 0.0, 1.0, 2.0]), "f_dc": np.zeros((n, 3))})
    g.last_seen = torch.tensor([9, 1, 5, 3, 5, 2])
    assert g.prune_mask(0.005, 10).tolist() == [False, True, True, True, True, True]  # sigmoid(−9) ≈ 1e-4
    # cap 3 among the five opaque ones: the last seen (frames 5, 5, 3) stay
    assert g.prune_mask(0.005, 3).tolist() == [False, False, True, True, True, False]


def test_snapshot_restore_is_independent_of_later_changes():
    K, depth, image = _plane()
    g = GaussianModel()
    g.append(g.candidates_from_rgbd(image, depth, np.ones(depth.shape, bool), K, np.eye(4), 4, opacity=0.5), 1)
    before = g.state_dict()
    snap = g.snapshot()
    with torch.no_grad():
        g.means += 1.0  # in place, as an optimiser step
    g.visits += 3
    g.keep(torch.arange(len(g)) < 5)
    g.restore(snap)
    for name, v in before.items():
        assert torch.equal(getattr(g, name), v), name
