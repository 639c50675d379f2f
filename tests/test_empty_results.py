"""No run that did nothing ends as a success (docs/reliability.md): metric maps out of range, a run
that mapped nothing, masks of the wrong polarity."""

from __future__ import annotations

import logging
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig
from t2m.io.sources import open_sequence
from t2m.synthetic import write_sequence

SYNTH = DEFAULT_CONFIG.parent / "synthetic.yaml"
FAST = ["--config", str(SYNTH), "-q", "--set", "mapping.iterations=2", "--set", "mapping.iterations_first=4"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("empty") / "seq"
    write_sequence(SynthConfig(frames=3, width=96, height=80, seed=1, deform="tool", motion="moving", pngs=True,
                               mono=True), out, progress=False)
    return out


def _maps(scene: Path, to: Path, source: str, factor: float) -> Path:
    to.mkdir()
    for f in sorted((scene / "mono" / source).glob("*.npy")):
        np.save(to / f.name, np.load(f) * np.float32(factor))
    return to


@pytest.mark.parametrize("command", ["run", "odometry"])
@pytest.mark.parametrize("source, factor", [("depth_metric", 10.0), ("depth_metric", 100.0),
                                            ("depth_metric", 0.1), ("depth_inverse", 1.0)])
def test_metric_maps_out_of_the_depth_range_are_refused_naming_the_map(scene, tmp_path, capsys, source, factor,
                                                                      command):
    maps = _maps(scene, tmp_path / "maps", source, factor)
    ws = tmp_path / "ws"
    assert main([command, str(scene / "mono"), "--out", str(ws), "--monocular", "--depth-kind", "metric",
                 "--depth-dir", str(maps), *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"t2m: error: {maps / '000000.npy'}: 0.0 % of the map lies within "
                                               "depth.min_depth..max_depth"), err
    assert not ws.exists() or not any(ws.iterdir())


def test_the_right_unit_passes_the_same_check(scene, tmp_path):
    from t2m.chain import FrontEnd
    from t2m.config import load_config
    from t2m.pipeline import check_metric_maps

    cfg = load_config(SYNTH)
    cfg.monocular.enabled, cfg.monocular.depth_dir = True, str(_maps(scene, tmp_path / "dm", "depth_metric", 10.0))
    cfg.monocular.depth_scale = 0.1  # maps in decimetres, said so: accepted
    front = FrontEnd.open(scene / "mono", cfg)
    try:
        check_metric_maps(front, 0)
    finally:
        front.close()


def test_a_run_that_mapped_nothing_is_no_success(scene, tmp_path, monkeypatch, capsys):
    import t2m.pipeline

    real = t2m.pipeline.Pipeline.summary
    monkeypatch.setattr(t2m.pipeline.Pipeline, "summary", lambda self: {**real(self), "n_gaussians": 0})
    ws = tmp_path / "ws"
    assert main(["run", str(scene), "--out", str(ws), *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"t2m: error: {ws}: the run mapped nothing (0 Gaussians after 3 frames): no frame had usable "
                   "depth; see WS/run.log and the depth maps"]
    assert (ws / "metrics.json").is_file()  # what it wrote stays, for the diagnosis


def test_an_inverted_mask_folder_is_warned_about_once(scene, tmp_path, caplog):
    seq = tmp_path / "seq"
    shutil.copytree(scene, seq, ignore=shutil.ignore_patterns("mono", "gt"))
    for p in sorted((seq / "masks").glob("*.png")):
        m = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        m[:] = 0
        m[:4, :4] = 255  # 0.2 % tissue: a tool mask of the other polarity
        cv2.imwrite(str(p), m)
    with caplog.at_level(logging.WARNING, logger="t2m.io.sources"), open_sequence(seq) as src:
        for i in range(len(src)):
            src.frame(i)
    warned = [r.getMessage() for r in caplog.records if "as tool" in r.getMessage()]
    assert len(warned) == 1 and "marks 100 % of the frame as tool" in warned[0] and "inverted mask" in warned[0]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="t2m.io.sources"), open_sequence(scene) as src:
        src.frame(0)  # the scene's own masks: mostly tissue, no warning
    assert not [r for r in caplog.records if "as tool" in r.getMessage()]


def test_millimetre_maps_run_with_the_scale_the_docs_give_and_are_refused_without(scene, tmp_path, capsys):
    maps = _maps(scene, tmp_path / "mm", "depth_metric", 1000.0)  # .npy in millimetres
    argv = ["odometry", str(scene / "mono"), "--monocular", "--depth-kind", "metric", "--depth-dir", str(maps), *FAST]
    assert main(argv[:2] + ["--out", str(tmp_path / "a")] + argv[2:]) == 2
    assert "median 60.35 m" in capsys.readouterr().err
    assert main(argv[:2] + ["--out", str(tmp_path / "b"), "--depth-scale", "0.001"] + argv[2:]) == 0
    z = np.load(tmp_path / "b" / "depth" / "000000.npy")
    assert 0.04 < float(np.median(z[z > 0])) < 0.08  # metres, as the maps / 1000
