"""Per-frame deformation history (``t2m render --frame``) and the mapper's device choice (``--device``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from t2m.config import MappingConfig, SynthConfig
from t2m.errors import InputError
from t2m.mapping.deformation import AnchorDeformation, DeformationHistory
from t2m.mapping.mapper import Mapper, resolve_device
from t2m.synthetic import SyntheticScene

W, H = 160, 128


def test_history_keys_states_by_anchor_id_through_adds_and_prunes():
    d = AnchorDeformation(k=2, alpha=45.0)
    d.add_anchors(np.array([[0.0, 0, 0.05], [0.01, 0, 0.05], [0.0, 0.01, 0.05]]))
    d.translation = torch.tensor([[1e-3, 0, 0], [2e-3, 0, 0], [3e-3, 0, 0]])
    h = DeformationHistory()
    h.record(0, d)
    # later: anchor 1 pruned, one anchor added next to anchor 0, the state changes
    d.keep_anchors(np.array([True, False, True]))
    d.add_anchors(np.array([[0.0005, 0, 0.05]]))
    d.translation = torch.full((3, 3), 9e-3)
    h.record(1, d)
    assert d.anchor_ids.tolist() == [0, 2, 3]
    t0, q0 = h.state_for(0, d)
    # anchors that existed at frame 0 get their frame-0 state ...
    np.testing.assert_allclose(t0[:2].numpy(), [[1e-3, 0, 0], [3e-3, 0, 0]], rtol=0, atol=1e-9)
    # ... the later anchor the eq.-5 interpolation of frame 0's anchors at its position (mostly anchor 0)
    assert 1e-3 < float(t0[2, 0]) < 2e-3 and torch.all(q0 == 0)
    t1, _ = h.state_for(1, d)
    np.testing.assert_array_equal(t1.numpy(), d.translation.numpy())
    with pytest.raises(InputError, match=r"frame 5: no deformation state recorded for it \(recorded: 0\.\.1"):
        h.state_for(5, d)
    back = DeformationHistory.from_arrays(h.arrays())
    np.testing.assert_array_equal(back.state_for(0, d)[0].numpy(), t0.numpy())


@pytest.fixture(scope="module")
def mapped():
    sc = SyntheticScene(SynthConfig(frames=4, width=W, height=H, deform="breathing", motion="moving",
                                    breathing_amplitude=0.004, breathing_period=6))
    m = Mapper(sc.K, W, H, MappingConfig(iterations_first=40, iterations=8, pose_iterations=3))
    frames = [sc.render(t, tracks=True) for t in range(4)]
    born0 = None
    for t, f in enumerate(frames):
        corr = None
        if t:
            p = frames[t - 1].tracks
            vis = p["visible"] & f.tracks["visible"]
            corr = (p["points"][vis], f.tracks["points"][vis], np.ones(int(vis.sum()), np.float32))
        m.process(t, f.left, f.depth_left, f.mask_left, f.T_w_c, False, corr)
        if t == 0:
            born0 = len(m.gaussians)
    return sc, frames, m, born0


def test_render_and_arrays_at_a_past_frame(mapped):
    sc, frames, m, born0 = mapped
    T = frames[0].T_w_c
    assert len(m.history) == 4
    np.testing.assert_array_equal(m.render(T, frame=3)["rgb"], m.render(T)["rgb"])  # the last frame = now
    g_now, g0 = m.gaussian_arrays(), m.gaussian_arrays(frame=0)
    assert len(g0["means"]) == int((m.gaussians.born <= 0).sum()) <= born0 < len(g_now["means"])
    # the anchors moved after frame 0: frame 0's centres are not the current ones
    sel = (m.gaussians.born <= 0).numpy()
    assert float(np.abs(g0["means"] - g_now["means"][sel]).max()) > 1e-5
    assert not np.array_equal(m.render(T, frame=0)["depth"], m.render(T)["depth"])
    # the history survives a checkpoint
    m2 = Mapper(sc.K, W, H, m.cfg)
    m2.load_state_dict(m.state_dict())
    np.testing.assert_array_equal(m2.gaussian_arrays(frame=0)["means"], g0["means"])
    off = Mapper(sc.K, W, H, MappingConfig(record_deformation=False))
    with pytest.raises(InputError, match="record_deformation"):
        off.gaussian_arrays(frame=0)


def test_device_choice():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    m = Mapper(np.array([[100.0, 0, 80], [0, 100, 64], [0, 0, 1]]), W, H, MappingConfig(device="auto"))
    assert m.gaussians.means.device.type == resolve_device("auto").type
    with pytest.raises(InputError, match="expected cpu, cuda or auto"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(InputError, match=r"device 'cuda': torch sees no CUDA GPU .*use --device cpu or auto"):
            Mapper(np.eye(3) * 100 + np.diag([0, 0, -99]), W, H, MappingConfig(device="cuda"))


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU (the GPU path is untested here)")
def test_cuda_mapper_runs_a_frame(mapped):
    sc, frames, _, _ = mapped
    f = frames[0]
    m = Mapper(sc.K, W, H, MappingConfig(iterations_first=10, device="cuda"))
    r = m.process(0, f.left, f.depth_left, f.mask_left, f.T_w_c, False)
    assert m.gaussians.means.is_cuda and np.isfinite(r.psnr)
