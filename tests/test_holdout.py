"""``run.holdout_every`` / ``t2m run --holdout K``: the EndoNeRF-style test split on a small synthetic scene."""

from __future__ import annotations

import numpy as np
import pytest

from t2m.config import DEFAULT_CONFIG, SynthConfig, load_config
from t2m.pipeline import Pipeline
from t2m.synthetic import write_sequence

FAST = ["mapping.iterations=4", "mapping.iterations_first=15", "mapping.pose_iterations=2",
        "run.checkpoint_every=0", "mapping.max_gaussians=3000"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    seq = tmp_path_factory.mktemp("holdout") / "seq"
    write_sequence(SynthConfig(frames=7, width=160, height=128, seed=2, deform="none", motion="moving", pngs=True),
                   seq, progress=False)
    out = {}
    for k in (0, 3):
        ws = seq.parent / f"ws{k}"
        cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml", FAST + [f"run.holdout_every={k}"])
        pipe = Pipeline(seq, ws, cfg)
        summary = pipe.run()
        assert (ws / "metrics.json").is_file()
        out[k] = (summary, [r.as_dict() for r in pipe.records], pipe)
    return out


def test_every_kth_frame_is_rendered_not_mapped(runs):
    summary, frames, pipe = runs[3]
    held = [f["frame"] for f in frames if f["status"].endswith("/held out")]
    assert held == [3, 6]  # positions 3 and 6; never the first frame
    for f in frames:
        if f["frame"] in held:
            assert np.isnan(f["psnr"]) and np.isfinite(f["psnr_holdout"]) and f["psnr_holdout"] > 15
            assert f["frame"] not in pipe.refined  # the front end's pose, not refined
        else:
            assert np.isfinite(f["psnr"]) and np.isnan(f["psnr_holdout"])
    assert summary["holdout_frames"] == 2
    assert summary["psnr_holdout_mean"] == pytest.approx(np.mean([f["psnr_holdout"] for f in frames
                                                                  if f["frame"] in held]))
    # the mapper saw 5 frames: the held-out ones added nothing
    assert pipe.mapper.n_frames == 5


def test_without_holdout_every_frame_is_mapped(runs):
    summary, frames, pipe = runs[0]
    assert pipe.mapper.n_frames == 7 and "psnr_holdout_mean" not in summary
    assert all(np.isnan(f["psnr_holdout"]) for f in frames)


def test_cli_flag(tmp_path):
    from t2m.cli.main import main

    assert main(["run", str(tmp_path / "none"), "--out", str(tmp_path / "ws"), "--holdout", "-1"]) == 2
