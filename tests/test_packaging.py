"""The built wheel is complete: installed from it (not from the source tree), t2m finds its configs and runs."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel_site(tmp_path_factory) -> Path:
    """The wheel's files unpacked, as pip would place them in site-packages."""
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                            "-w", str(out), str(ROOT)], capture_output=True, text=True)
    if build.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{build.stderr[-2000:]}")
    (whl,) = out.glob("t2m-*.whl")
    site = out / "site"
    with zipfile.ZipFile(whl) as z:
        z.extractall(site)
    return site


def test_the_wheel_ships_the_configs_and_the_rasterizer_source(wheel_site):
    for rel in ("t2m/configs/default.yaml", "t2m/configs/synthetic.yaml", "t2m/py.typed",
                "t2m/mapping/rasterizer/csrc/rasterize.cpp", "t2m/chain.py"):
        assert (wheel_site / rel).is_file(), rel


def test_t2m_demo_runs_from_the_wheel_alone(wheel_site, tmp_path):
    code = ("import sys, t2m; from t2m.config import DEFAULT_CONFIG; "
            "assert str(DEFAULT_CONFIG).startswith(sys.argv[1]), (t2m.__file__, DEFAULT_CONFIG); "
            "from t2m.cli.main import main; "
            "sys.exit(main(['demo', '--out', sys.argv[2], '--frames', '3', '--size', '96x80', '-q', "
            "'--set', 'mapping.iterations=2', '--set', 'mapping.iterations_first=5']))")
    env = dict(os.environ, PYTHONPATH=str(wheel_site), OMP_WAIT_POLICY="PASSIVE")
    r = subprocess.run([sys.executable, "-c", code, str(wheel_site), str(tmp_path / "demo")], cwd=tmp_path,
                       env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ATE mm" in r.stdout and (tmp_path / "demo" / "ws" / "trajectory.tum").is_file()
