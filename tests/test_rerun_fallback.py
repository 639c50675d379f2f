"""`--rerun` (spawn) on a machine without a display records into WS/rerun.rrd with one warning; Gaussians
are logged as ellipsoids."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

pytest.importorskip("rerun")


def test_spawn_without_a_display_records_into_the_workspace(tmp_path, monkeypatch, caplog):
    from t2m.viz.rerun import FALLBACK_RECORDING, RerunLogger, gaussian_ellipsoids, read_recording

    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    pipe = SimpleNamespace(ws=SimpleNamespace(root=tmp_path))
    viz = RerunLogger(pipe, "spawn")
    assert viz.target == str(tmp_path / FALLBACK_RECORDING)
    assert any("cannot start the Rerun viewer" in r.getMessage() and "no display" in r.getMessage()
               for r in caplog.records)
    g = {"means": np.zeros((2, 3), np.float32), "f_dc": np.zeros((2, 3), np.float32),
         "opacity_logits": np.zeros(2, np.float32), "log_scales": np.log(np.full((2, 3), 0.001, np.float32)),
         "quats_wxyz": np.tile(np.array([1, 0, 0, 0], np.float32), (2, 1))}
    viz.rec.set_time("frame", sequence=0)
    viz.rec.log("world/gaussians", gaussian_ellipsoids(viz.rr, g))
    viz.close()
    rec = read_recording(tmp_path / FALLBACK_RECORDING)
    comps = rec["/world/gaussians"]["components"]
    assert len(comps["Ellipsoids3D:centers"][0]) == 2
    assert np.allclose(comps["Ellipsoids3D:half_sizes"][0], 0.001)
    assert np.allclose(comps["Ellipsoids3D:quaternions"][0][0], [0, 0, 0, 1])  # xyzw
