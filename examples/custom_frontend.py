"""Plug your own depth estimator and point tracker into t2m.

    python examples/custom_frontend.py [--data SEQ] [--out DIR]

t2m's front end takes any :class:`~t2m.frontend.depth.DepthEstimator` (a learned stereo
network, precomputed maps, ...) and any :class:`~t2m.frontend.tracking.PointTracker` (a
learned tracker such as CoTracker, ...). Here: OpenCV's plain block matcher instead of
SGBM + WLS, and the LK tracker with a confidence floor. Both go to the same front end that
``t2m run`` uses (:class:`t2m.chain.FrontEnd`) and on into the full run (:class:`t2m.pipeline.Pipeline`).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np

from t2m.chain import FrontEnd
from t2m.config import DEFAULT_CONFIG, load_config
from t2m.frontend.depth import DepthEstimator, DepthResult
from t2m.frontend.tracking import Correspondences, LKTracker, PointTracker
from t2m.imageops import rgb_to_grey, to_uint8
from t2m.pipeline import Pipeline
from t2m.synthetic import write_sequence


class BlockMatchingDepth(DepthEstimator):
    """Depth from OpenCV's StereoBM on a rectified pair: depth = f·B / disparity."""

    def __init__(self, fB: float, num_disparities: int = 32, block_size: int = 9):
        self.fB = float(fB)
        self.bm = cv2.StereoBM_create(numDisparities=num_disparities, blockSize=block_size)

    def estimate(self, left, right, mask=None) -> DepthResult:
        grey = [rgb_to_grey(to_uint8(a)) for a in (left, right)]
        disparity = self.bm.compute(grey[0], grey[1]).astype(np.float32) / 16.0  # fixed point, 4 bits
        valid = disparity > 0.5
        if mask is not None:
            valid &= mask
        depth = np.where(valid, self.fB / np.maximum(disparity, 1e-6), 0.0).astype(np.float32)
        return DepthResult(depth=depth, disparity=np.where(valid, disparity, 0.0).astype(np.float32), valid=valid)


class ConfidentTracker(PointTracker):
    """LK tracks, keeping only the pairs a user trusts (confidence >= floor)."""

    def __init__(self, config, floor: float = 0.5):
        self.inner, self.floor = LKTracker(config), float(floor)
        self.window_size = self.inner.window_size

    def reset(self) -> None:
        self.inner.reset()

    def step(self, index, image, mask=None) -> Correspondences:
        c = self.inner.step(index, image, mask)
        keep = c.confidence >= self.floor
        return Correspondences(frame=c.frame, prev_frame=c.prev_frame, prev=c.prev[keep], cur=c.cur[keep],
                               confidence=c.confidence[keep], track_id=c.track_id[keep], n_lost=c.n_lost,
                               n_seeded=c.n_seeded)

    def live(self):
        return self.inner.live()

    def window(self):
        return self.inner.window()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="a sequence folder (default: write a synthetic one)")
    ap.add_argument("--out", default="example_out/custom")
    ap.add_argument("--frames", type=int, default=8)
    args = ap.parse_args(argv)

    out = Path(args.out)
    cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml",
                      ["mapping.iterations=5", "mapping.iterations_first=30"])
    data = Path(args.data) if args.data else out / "scene"
    if args.data is None:
        cfg.synth.frames, cfg.synth.width, cfg.synth.height, cfg.synth.pngs = args.frames, 160, 128, True
        write_sequence(cfg.synth, data, overwrite=True, progress=False)

    # 1. the front end alone, with both plug-ins
    # the estimator is built from the rectifier (it needs the rig's f·B); the tracker from the config
    def depth(rectifier):
        return BlockMatchingDepth(rectifier.fB)

    with FrontEnd.open(data, cfg, estimator=depth, tracker=ConfidentTracker(cfg.tracking)) as fe:
        for t in range(len(fe)):
            step = fe.step(t)
            print(f"frame {t}: {step.result.status:<8} depth valid on {100 * (step.depth > 0).mean():4.1f} % "
                  f"of pixels, {len(step.result.correspondences.cur)} track pairs")
        moved = fe.trajectory("raw").T_w_c[:, :3, 3]
        print(f"front end: the camera moved {1e3 * np.linalg.norm(moved[-1] - moved[0]):.2f} mm")

    # 2. the whole online run with the same plug-ins
    summary = Pipeline(data, out / "ws", cfg, estimator=depth, tracker=ConfidentTracker(cfg.tracking),
                       overwrite=True).run()
    # StereoBM leaves holes where SGBM + WLS fills them in: the map (and so the PSNR on tissue) covers
    # only the pixels with depth; compare with `python examples/run_sequence.py` on the same scene
    print(f"t2m run with StereoBM depth and the confident tracker: mean PSNR {summary['psnr_mean']:.2f} dB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
