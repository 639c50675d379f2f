"""Every script in examples/ runs and says what it promises (small sizes)."""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _run(name: str, argv: list[str], capsys) -> str:
    old = sys.argv
    sys.argv = [str(EXAMPLES / name), *argv]
    try:
        with pytest.raises(SystemExit) as done:
            runpy.run_path(str(EXAMPLES / name), run_name="__main__")
    finally:
        sys.argv = old
    assert done.value.code == 0
    return capsys.readouterr().out


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("examples")


def test_run_sequence_then_export_and_inspect(run_dir, capsys):
    out = _run("run_sequence.py", ["--out", str(run_dir / "run"), "--frames", "6", "--set", "mapping.iterations=3",
                                   "--set", "mapping.iterations_first=20"], capsys)
    assert "6 frames, mean PSNR" in out and "camera travelled" in out
    ws = run_dir / "run" / "ws"
    out = _run("export_mesh.py", [str(ws), "--out", str(run_dir / "export")], capsys)
    assert "mesh:" in out and (run_dir / "export" / "mesh.ply").is_file()
    assert (run_dir / "export" / "gaussians.ply").is_file()
    out = _run("inspect_pose_graph.py", [str(ws)], capsys)
    assert "static" in out and "poses" in out


def test_custom_frontend(run_dir, capsys):
    out = _run("custom_frontend.py", ["--out", str(run_dir / "custom"), "--frames", "4"], capsys)
    assert out.count("track pairs") == 4 and "StereoBM" in out and "mean PSNR" in out
