"""Shared synthetic sequences for the front-end tests (rendered once per session)."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.config import SynthConfig
from t2m.synthetic import SyntheticScene

NOISE = 2.0 / 255.0  # image noise of written frames (t2m synth default)


class Sequence:
    """A rendered intermittent `tool` scene: noisy left images, masks, GT depth and tracks."""

    def __init__(self, seed: int, frames: int = 60, motion: str = "intermittent"):
        self.scene = SyntheticScene(SynthConfig(frames=frames, seed=seed, motion=motion, deform="tool"))
        rng = np.random.default_rng([seed, 99])
        self.images, self.masks, self.depths, self.tracks = [], [], [], []
        for t in range(frames):
            f = self.scene.render(t, tracks=True)
            noisy = f.left + rng.normal(scale=NOISE, size=f.left.shape).astype(np.float32)
            self.images.append(np.clip(noisy, 0.0, 1.0))
            self.masks.append(f.mask_left)
            self.depths.append(f.depth_left)
            self.tracks.append(f.tracks)
        self.K = self.scene.K
        self.poses = self.scene.poses_left()
        self.moving = self.scene.camera_moving()


_CACHE: dict[tuple, Sequence] = {}


@pytest.fixture(scope="session")
def sequences():
    """``sequences(seed, frames=60, motion="intermittent")`` -> a cached Sequence."""

    def get(seed: int, frames: int = 60, motion: str = "intermittent") -> Sequence:
        key = (seed, frames, motion)
        if key not in _CACHE:
            _CACHE[key] = Sequence(seed, frames, motion)
        return _CACHE[key]

    return get
