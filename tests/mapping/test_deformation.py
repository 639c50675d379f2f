"""Anchor deformation (paper §2.2, eqs. 4–5): identity at zero, eq.-5 weights, kNN reuse, interpolation."""

import numpy as np
import pytest
import torch

from t2m.errors import InputError
from t2m.mapping.deformation import AnchorDeformation, anchor_weights, quat_multiply

ALPHA = 45.0


def _setup(n_anchors=12, n_gauss=300, seed=0):
    rng = np.random.default_rng(seed)
    anchors = rng.uniform(-0.02, 0.02, (n_anchors, 3))
    means = rng.uniform(-0.02, 0.02, (n_gauss, 3))
    d = AnchorDeformation(k=4, alpha=ALPHA)
    d.add_anchors(anchors)
    d.bind(means)
    return d, anchors, means, rng


def _brute_weights(means, anchors, k=4):
    dist = np.linalg.norm(means[:, None] - anchors[None], axis=-1)
    idx = np.argsort(dist, 1)[:, :k]
    dk = np.take_along_axis(dist, idx, 1)
    w = np.exp(-ALPHA * dk)
    return idx, w / w.sum(1, keepdims=True)


def test_zero_deformation_is_the_identity_bitwise():
    d, _, means, rng = _setup()
    m = torch.tensor(means, dtype=torch.float32)
    q = torch.tensor(rng.normal(size=(len(means), 4)), dtype=torch.float32)
    m2, q2 = d.deform(m, q)
    assert torch.equal(m2, m)
    assert torch.equal(q2, q)


def test_weights_follow_eq5_and_are_normalised():
    d, anchors, means, _ = _setup()
    idx, w = _brute_weights(means, anchors)
    np.testing.assert_array_equal(d.nbr_idx.numpy(), idx)
    np.testing.assert_allclose(d.nbr_w.numpy(), w, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(d.nbr_w.sum(1).numpy(), 1.0, atol=1e-6)
    # far from every anchor the weights stay finite and normalised (no 0/0)
    far = anchor_weights(np.array([[10.0, 10.001, 10.002, 10.003]]), ALPHA)
    assert np.isfinite(far).all() and abs(far.sum() - 1) < 1e-12


def test_interpolated_displacement_matches_eq5():
    d, anchors, means, rng = _setup()
    dP = rng.normal(scale=1e-3, size=anchors.shape)
    d.translation = torch.tensor(dP, dtype=torch.float32)
    idx, w = _brute_weights(means, anchors)
    want = (w[..., None] * dP[idx]).sum(1)  # paper eq. 5
    got = d.displacement().numpy()
    np.testing.assert_allclose(got, want, atol=1e-8)
    m2, _ = d.deform(torch.tensor(means, dtype=torch.float32), torch.tensor([[1.0, 0, 0, 0]]).repeat(len(means), 1))
    np.testing.assert_allclose(m2.numpy() - means, want, atol=1e-7)


def test_uniform_translation_moves_every_gaussian_by_it():
    d, anchors, means, _ = _setup()
    t = np.array([1e-3, -2e-3, 5e-4])
    d.translation = torch.tensor(np.tile(t, (len(anchors), 1)), dtype=torch.float32)
    np.testing.assert_allclose(d.displacement().numpy(), np.tile(t, (len(means), 1)), atol=1e-8)


def test_neighbour_lists_rebuilt_only_when_anchors_change():
    d, anchors, means, rng = _setup()
    assert d.n_rebuilds == 1
    tree = d._nns
    d.bind_new(rng.uniform(-0.02, 0.02, (50, 3)))
    assert d.n_rebuilds == 1 and d._nns is tree and d.n_bound == len(means) + 50
    d.translation = d.translation + 1e-3  # a state change is no anchor change
    d.deform(torch.zeros(d.n_bound, 3), torch.tensor([[1.0, 0, 0, 0]]).repeat(d.n_bound, 1))
    assert d.n_rebuilds == 1
    d.add_anchors(rng.uniform(-0.02, 0.02, (3, 3)))
    assert d.n_rebuilds == 2 and d._nns is not tree
    assert d.anc_idx.shape == (15, 4)


def test_anchor_graph_excludes_self_and_rest_lengths():
    d, anchors, _, _ = _setup()
    idx = d.anc_idx.numpy()
    assert not (idx == np.arange(len(anchors))[:, None]).any()
    rest = np.linalg.norm(anchors[idx] - anchors[:, None], axis=-1)
    np.testing.assert_allclose(d.anc_d0.numpy(), rest, rtol=1e-5)


def test_rotation_offset_rotates_orientation_not_centre():
    d, anchors, means, _ = _setup()
    dq = torch.zeros(len(anchors), 4)
    dq[:, 3] = np.tan(0.1)  # normalize([1, 0, 0, tan 0.1]) = rotation of 0.2 rad about z
    d.dquat = dq
    q = torch.tensor([[1.0, 0, 0, 0]]).repeat(len(means), 1)
    m2, q2 = d.deform(torch.tensor(means, dtype=torch.float32), q)
    np.testing.assert_array_equal(m2.numpy(), means.astype(np.float32))
    np.testing.assert_allclose(q2.numpy(), np.tile([np.cos(0.1), 0, 0, np.sin(0.1)], (len(means), 1)), atol=1e-6)


def test_quat_multiply_identity_and_inverse():
    q = torch.nn.functional.normalize(torch.randn(5, 4, generator=torch.Generator().manual_seed(0)), dim=-1)
    e = torch.tensor([1.0, 0, 0, 0]).expand(5, 4)
    assert torch.equal(quat_multiply(e, q), q)
    conj = q * torch.tensor([1.0, -1, -1, -1])
    torch.testing.assert_close(quat_multiply(q, conj), e, atol=1e-6, rtol=0)


def test_state_dict_round_trip_rebinds():
    d, anchors, means, rng = _setup()
    d.translation = torch.tensor(rng.normal(scale=1e-3, size=anchors.shape), dtype=torch.float32)
    e = AnchorDeformation()
    e.load_state_dict(d.state_dict(), means)
    torch.testing.assert_close(e.displacement(), d.displacement())


def test_fewer_anchors_than_k_and_bad_arguments():
    d = AnchorDeformation(k=4)
    with pytest.raises(InputError):
        d.neighbours(np.zeros((1, 3)))
    d.add_anchors(np.array([[0.0, 0, 0], [0.01, 0, 0]]))
    idx, w = d.neighbours(np.array([[0.002, 0, 0]]))
    assert idx.shape == (1, 4) and abs(float(w.sum()) - 1) < 1e-6
    with pytest.raises(InputError):
        AnchorDeformation(k=0)


def test_snapshot_restore_is_independent_of_later_changes():
    d, anchors, means, rng = _setup()
    before = d.state_dict()
    n_rebuilds = d.n_rebuilds
    snap = d.snapshot()
    with torch.no_grad():
        d.translation += 1e-3  # in place, as an optimiser step
    d.add_anchors(rng.uniform(-0.02, 0.02, (3, 3)))
    d.bind(means)
    d.restore(snap)
    assert d.n_anchors == len(anchors) and d.n_rebuilds == n_rebuilds
    for name, v in before.items():
        got = getattr(d, name)
        assert (np.array_equal(got, v) if isinstance(v, np.ndarray) else
                torch.equal(got, v) if isinstance(v, torch.Tensor) else got == v), name


def test_prune_drops_rows_and_orphan_anchors_and_keeps_the_deformation():
    d, anchors, means, _ = _setup(n_anchors=12, n_gauss=300)
    with torch.no_grad():
        d.translation += torch.as_tensor(np.random.default_rng(3).normal(0, 1e-3, d.translation.shape),
                                         dtype=d.translation.dtype)
    # keep only the Gaussians bound to anchor 0 first: the anchors none of them uses go
    keep = d.nbr_idx[:, 0] == 0
    kept = means[keep.numpy()]
    nbr_pos = d.anchors[d.nbr_idx[keep].numpy()]  # (n, k, 3) each kept Gaussian's anchors, by position
    w_before = d.nbr_w[keep].clone()
    moved_before = d.displacement()[keep]
    d.prune(keep)
    assert d.n_bound == len(kept) and d.n_anchors < len(anchors)
    assert len(np.unique(d.nbr_idx.numpy())) == d.n_anchors  # every anchor left is used
    # the kept Gaussians keep their anchors and weights (renumbered, not re-bound): same deformation
    np.testing.assert_array_equal(d.anchors[d.nbr_idx.numpy()], nbr_pos)
    assert torch.equal(d.nbr_w, w_before)
    assert torch.equal(d.displacement(), moved_before)
    e, _, _, _ = _setup()
    e.prune(torch.ones(300, dtype=torch.bool))  # nothing removed: nothing changes
    assert e.n_anchors == len(anchors) and e.n_bound == 300
