"""Every stage that writes into a workspace: the lock, the fresh-workspace rule, inputs never deleted.

`t2m run`'s own rules are in ``tests/test_run_workspace.py``; here the same rules for the
stages one at a time (``rectify``, ``depth``, ``track``, ``gate``, ``odometry``, ``map``,
``export``, ``render``) and the inputs (``--depth-dir``, ``--prior``, ``--config``, the data)
that an ``--overwrite`` would otherwise delete before reading them.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from t2m.cli.main import main
from t2m.config import DEFAULT_CONFIG, SynthConfig
from t2m.errors import InputError
from t2m.io.workspace import WorkspaceLock
from t2m.synthetic import write_sequence

SYNTH = DEFAULT_CONFIG.parent / "synthetic.yaml"
FAST = ["--config", str(SYNTH), "-q", "--set", "mapping.iterations=2", "--set", "mapping.iterations_first=4"]


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """A 3-frame stereo scene at 96x80 with its monocular copy (``scene/mono``, metric maps)."""
    out = tmp_path_factory.mktemp("rules") / "seq"
    write_sequence(SynthConfig(frames=3, width=96, height=80, seed=1, deform="tool", motion="moving", pngs=True,
                               mono=True), out, progress=False)
    return out


def _one_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("t2m: error: "), err
    return err[0]


def _tree(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- 1. inputs inside what --overwrite removes


@pytest.mark.parametrize("command", ["run", "odometry"])
@pytest.mark.parametrize("overwrite", [True, False])
def test_depth_maps_inside_the_workspace_are_refused_never_deleted(scene, tmp_path, capsys, command, overwrite):
    ws = tmp_path / "ws"
    shutil.copytree(scene / "mono" / "depth_metric", ws / "depth")
    before = _tree(ws)
    argv = [command, str(scene / "mono"), "--out", str(ws), "--monocular", "--depth-kind", "metric",
            "--depth-dir", str(ws / "depth"), *FAST] + (["--overwrite"] if overwrite else [])
    assert main(argv) == 2
    err = _one_error(capsys)
    assert f"{ws / 'depth'}: the input of --depth-dir lies inside {ws / 'depth'}" in err, err
    assert "outputs of a run" not in err and ("--overwrite would delete it" in err) == overwrite, err
    assert _tree(ws) == before  # every map is still there, nothing written beside them


def test_a_monocular_folder_as_its_own_workspace_keeps_its_maps(scene, tmp_path, capsys):
    data = tmp_path / "mono"
    shutil.copytree(scene / "mono", data)
    shutil.move(data / "depth_metric", data / "depth")
    before = _tree(data)
    assert main(["run", str(data), "--out", str(data), "--monocular", "--depth-dir", str(data / "depth"),
                 "--overwrite", *FAST]) == 2
    assert "the input of --depth-dir lies inside" in _one_error(capsys)
    assert _tree(data) == before


def test_the_config_file_inside_the_workspace_is_refused(scene, tmp_path, capsys):
    ws = tmp_path / "ws"
    ws.mkdir()
    shutil.copy(SYNTH, ws / "config.yaml")
    assert main(["run", str(scene), "--out", str(ws), "--overwrite", "--config", str(ws / "config.yaml"), "-q"]) == 2
    assert f"{ws / 'config.yaml'}: the input of --config lies inside" in _one_error(capsys)
    assert (ws / "config.yaml").read_bytes() == SYNTH.read_bytes()


def test_check_fresh_workspace_inputs_and_links(tmp_path):
    from t2m.pipeline import check_fresh_workspace

    ws = tmp_path / "ws"
    (ws / "renders").mkdir(parents=True)
    (ws / "renders" / "prior.txt").write_text("0 0 0 0 0 0 0 1\n")
    (ws / "notes").mkdir()
    outside = tmp_path / "maps"
    outside.mkdir()
    (outside / "000000.npy").write_bytes(b"x")
    (ws / "depth").symlink_to(outside)  # a linked output is unlinked, what it points to is left alone
    with pytest.raises(InputError, match=r"prior.txt: the input of --prior lies inside .*renders"):
        check_fresh_workspace(ws, True, {"--prior": ws / "renders" / "prior.txt"})
    with pytest.raises(InputError, match=r"the input of --depth-dir lies inside .*depth"):
        check_fresh_workspace(ws, True, {"--depth-dir": ws / "depth"})  # the link itself would go
    assert (ws / "renders" / "prior.txt").is_file() and (ws / "depth").is_symlink()
    check_fresh_workspace(ws, True, {"--depth-dir": outside, "--config": ws / "notes" / "c.yaml", "x": None})
    assert sorted(p.name for p in ws.iterdir()) == ["notes"] and (outside / "000000.npy").is_file()


# ---------------------------------------------------------------- 2. every stage takes the lock


@pytest.mark.parametrize("argv", [
    ["rectify", "DATA", "--out", "WS"], ["odometry", "DATA", "--out", "WS"], ["depth", "WS"], ["track", "WS"],
    ["gate", "WS"], ["map", "WS"], ["export", "WS"], ["render", "WS"],
])
def test_every_stage_writing_into_a_workspace_takes_its_lock(scene, tmp_path, capsys, argv):
    ws = tmp_path / "ws"
    ws.mkdir()
    lock = WorkspaceLock(ws).acquire()  # what a `t2m run` into WS holds while it lasts
    try:
        argv = [str(scene) if a == "DATA" else str(ws) if a == "WS" else a for a in argv]
        assert main(argv + ["-q"]) == 2
        err = _one_error(capsys)
        assert "in use by another t2m run" in err and str(ws) in err, err
    finally:
        lock.release()
    assert list(ws.iterdir()) == []  # the refused stage wrote nothing


@pytest.mark.parametrize("command", ["odometry", "rectify"])
def test_stages_that_start_a_workspace_refuse_another_runs_outputs(scene, tmp_path, capsys, command):
    ws = tmp_path / "ws"
    ws.mkdir()
    (ws / "trajectory.tum").write_text("0 0 0 0 0 0 0 1\n")  # what a finished `t2m run` left
    (ws / "notes.txt").write_text("mine")
    assert main([command, str(scene), "--out", str(ws), *FAST]) == 2
    err = _one_error(capsys)
    assert "already holds the outputs of a run (trajectory.tum)" in err and "--overwrite" in err, err
    assert sorted(p.name for p in ws.iterdir()) == ["notes.txt", "trajectory.tum"]
    assert main([command, str(scene), "--out", str(ws), "--overwrite", *FAST]) == 0
    names = {p.name for p in ws.iterdir()}
    assert "trajectory.tum" not in names and {"notes.txt", "rectification.json"} <= names
    assert ".t2m.lock" not in names  # released


@pytest.mark.parametrize("command", ["rectify", "odometry"])
def test_a_wrong_data_path_with_overwrite_keeps_the_earlier_run(scene, tmp_path, capsys, command):
    ws = tmp_path / "ws"
    assert main([command, str(scene), "--out", str(ws), *FAST[:3]]) == 0
    before = _tree(ws)
    capsys.readouterr()
    assert main([command, str(tmp_path / "no_such_sequence"), "--out", str(ws), "--overwrite", *FAST[:3]]) == 2
    assert "no_such_sequence" in _one_error(capsys)
    assert _tree(ws) == before  # the sequence is opened before --overwrite removes anything
