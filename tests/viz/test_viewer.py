"""`t2m view`'s workspace reader (no browser): the map as at frame T, refresh of a workspace being written."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

from t2m.cli.main import main
from t2m.viz.viewer import SCENE_UNIT, WorkspaceView, covariances


def test_covariances_are_r_s2_rt():
    from t2m.geometry.se3 import quat_wxyz_to_matrix

    rng = np.random.default_rng(0)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    s = rng.uniform(0.1, 2.0, size=(5, 3))
    C = covariances(q, s)
    for i in range(5):
        R = quat_wxyz_to_matrix(q[i])
        np.testing.assert_allclose(C[i], R @ np.diag(s[i] ** 2) @ R.T, atol=1e-12)
        np.testing.assert_allclose(np.sort(np.linalg.eigvalsh(C[i])), np.sort(s[i] ** 2), rtol=1e-9)


def test_map_as_at_frame_t_is_the_recorded_deformation(run_ws):
    from t2m.config import load_config
    from t2m.stages import restore_mapper

    v = WorkspaceView(run_ws)
    assert {"map", "trajectory"} <= v.refresh()
    assert v.mapped == list(range(12)) and v.last_frame == 11 and len(v.frames) == 12
    assert {v.gate[f] for f in range(4, 8)} == {"open"} and v.gate[2] == "closed"
    assert v.gt_centres is not None and v.gt_centres.shape == (12, 3)
    # the ground truth aligned onto the estimate lies within a few mm of it
    assert np.abs(v.gt_centres - v.T_w_c[:, :3, 3]).max() < 5e-3
    mapper, _ = restore_mapper(run_ws, load_config(run_ws / "config.yaml"))
    for t in (0, 11):
        sp, ref = v.splats(t), mapper.gaussian_arrays(t)
        np.testing.assert_allclose(sp["centers"], SCENE_UNIT * ref["means"], rtol=1e-6, atol=1e-6)
        assert sp["opacities"].shape == (len(ref["means"]), 1) and (0 < sp["opacities"]).all()
    assert len(v.splats(0)["centers"]) < len(v.splats(11)["centers"])  # Gaussians born after frame 0 are not there
    r0, r11 = v.render(0), v.render(11)
    assert r0.shape == (96, 128, 3) and r0.dtype == np.uint8 and np.abs(r0.astype(int) - r11).mean() > 0.5
    assert v.input_frame(5).shape == (96, 128, 3)
    assert v.nearest_mapped(7.4) == 7 and v.nearest_mapped(-3) == 0
    assert v.refresh() == set()  # nothing changed since


def test_follows_a_workspace_being_written(run_ws, tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    v = WorkspaceView(ws)
    v.refresh()
    assert v.mapper is None and "no checkpoint yet" in v.status() and v.nearest_mapped(3) is None
    for name in ("rectification.json", "config.yaml", "gate.csv", "odometry.tum"):
        shutil.copy2(run_ws / name, ws / name)
    assert "trajectory" in v.refresh()
    assert len(v.frames) == 12 and v.mapper is None
    (ws / "checkpoint").mkdir()
    shutil.copy2(run_ws / "checkpoint" / "state.pt", ws / "checkpoint" / "state.pt")
    assert "map" in v.refresh()
    assert v.mapped == list(range(12)) and "no checkpoint" not in v.status()
    time.sleep(0.01)
    (ws / "checkpoint" / "state.pt").write_bytes(b"torn")  # a checkpoint being replaced: kept, retried next look
    v.refresh()
    assert v.mapped == list(range(12)) and "checkpoint not readable" in v.status()


def test_view_refuses_bad_input(tmp_path, capsys):
    pytest.importorskip("viser")
    assert main(["view", str(tmp_path / "nope")]) == 2
    assert "workspace not found" in capsys.readouterr().err
    (tmp_path / "f").write_text("x")
    assert main(["view", str(tmp_path / "f")]) == 2
    assert "is not a folder" in capsys.readouterr().err
    assert main(["view", str(tmp_path), "--port", "0"]) == 2
    assert "--port 0" in capsys.readouterr().err
