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
    from t2m.io.sources import read_image_rgb

    np.testing.assert_array_equal(r0, np.rint(255 * read_image_rgb(run_ws / "renders" / "000000.png")))  # the run's
    without = WorkspaceView(run_ws)
    without.refresh()
    without.ws = run_ws / "no_such_folder"  # no renders/: the checkpoint's map rendered as at T
    m0 = without.render(0)
    assert m0.shape == (96, 128, 3) and np.abs(m0.astype(int) - r0).mean() < 20
    assert v.input_frame(5).shape == (96, 128, 3)
    assert v.nearest_mapped(7.4) == 7 and v.nearest_mapped(-3) == 0
    assert v.refresh() == set()  # nothing changed since


def test_follows_a_workspace_being_written(run_ws, tmp_path):
    ws = tmp_path / "ws"
    ws.mkdir()
    v = WorkspaceView(ws)
    v.refresh()
    assert v.mapper is None and "no checkpoint yet" in v.status() and v.nearest_mapped(3) is None
    assert "no renders yet" in v.status()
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


def test_core_install_does_not_pull_the_viewer(tmp_path):
    """viser / playwright are in the extra t2m[viz] only, and `t2m --help`, `t2m report` never import them."""
    import ast
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    call = next(n for n in ast.walk(ast.parse((root / "setup.py").read_text())) if isinstance(n, ast.Call)
                and getattr(n.func, "id", "") == "setup")
    kw = {k.arg: ast.literal_eval(k.value) for k in call.keywords if k.arg in ("install_requires", "extras_require")}
    assert not any(r.startswith(("viser", "playwright")) for r in kw["install_requires"])
    assert any(r.startswith("viser") for r in kw["extras_require"]["viz"])
    assert any(r.startswith("playwright") for r in kw["extras_require"]["viz"])
    code = ("import sys; from t2m.cli.main import build_parser; build_parser(); import t2m.viz.report, "
            "t2m.viz.viewer, t2m.cli.view; print(sorted(m for m in ('viser', 'playwright') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert out.stdout.strip() == "[]"


def test_run_view_serves_beside_the_run_and_stops_with_it(run_ws, fast_sets, tmp_path):
    """`t2m run --view PORT` from a script: the viewer serves during the run and ends with it."""
    import os
    import socket
    import subprocess
    import sys
    import urllib.request
    from pathlib import Path

    pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    root = Path(__file__).resolve().parents[2]
    cmd = [sys.executable, "-m", "t2m", "run", str(run_ws.parent / "seq"), "--out", str(tmp_path / "ws"), "-q",
           "--view", str(port)]
    for item in fast_sets:
        cmd += ["--set", item]
    env = {**os.environ, "PYTHONPATH": str(root), "no_proxy": "*"}
    run = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, stdin=subprocess.DEVNULL,
                           env=env)
    served = False
    while run.poll() is None and not served:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2) as r:
                served = r.status == 200 and b"<html" in r.read(4096).lower()
        except OSError:
            time.sleep(0.2)
    stdout, stderr = run.communicate(timeout=300)
    assert run.returncode == 0, stderr[-2000:]
    assert served, "the viewer never answered while the run went on"
    assert f"t2m run: starting the viewer of {tmp_path / 'ws'} on http://localhost:{port}" in stdout
    assert f"t2m view: http://localhost:{port}" in stdout and "t2m run: 12 frames" in stdout
    with socket.socket() as s:  # nobody listens any more
        assert s.connect_ex(("127.0.0.1", port)) != 0


def test_run_view_on_a_busy_port_is_refused_before_anything_is_written(run_ws, tmp_path, capsys):
    import socket

    pytest.importorskip("viser")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert main(["run", str(run_ws.parent / "seq"), "--out", str(tmp_path / "ws"), "--view", str(port)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"t2m: error: --view {port}: 127.0.0.1:{port} is in use")
    assert not (tmp_path / "ws").exists()
    assert main(["run", str(run_ws.parent / "seq"), "--out", str(tmp_path / "ws"), "--view", "70000"]) == 2
    assert "--view 70000: expected a port 1..65535" in capsys.readouterr().err
