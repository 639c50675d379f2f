"""The built wheel is complete: installed with pip into a fresh venv (not the source tree), its own `t2m`
console script finds the configs and runs the demo.

No network: the venv is made without pip, the wheel goes in with ``pip --python VENV --no-deps --no-index``,
and the dependencies come from the running interpreter's site-packages through a ``.pth`` file (a path
appended there is not processed for ``.pth`` files itself, so the source tree's editable install stays out).
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
                            "-w", str(out), str(ROOT)], capture_output=True, text=True)
    if build.returncode != 0:
        pytest.fail(f"pip wheel failed:\n{build.stderr[-2000:]}")
    (whl,) = out.glob("t2m-*.whl")
    return whl


def _clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    return {**env, "OMP_WAIT_POLICY": "PASSIVE", **extra}


@pytest.fixture(scope="module")
def venv(wheel, tmp_path_factory) -> Path:
    """A fresh venv with the wheel installed by pip; the dependencies borrowed from this interpreter."""
    root = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(root)], check=True)
    py = root / "bin" / "python"
    site = subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                          capture_output=True, text=True, check=True, env=_clean_env()).stdout.strip()
    deps = dict.fromkeys(sysconfig.get_paths()[k] for k in ("purelib", "platlib"))  # this interpreter's
    Path(site, "_t2m_test_deps.pth").write_text("".join(f"{p}\n" for p in deps))
    r = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index",
                        str(wheel)], capture_output=True, text=True, env=_clean_env())
    if r.returncode != 0:
        pytest.fail(f"pip install of the wheel failed:\n{r.stderr[-2000:]}")
    return root


def test_the_wheel_ships_the_configs_the_rasterizer_source_and_the_licence(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    for rel in ("t2m/configs/default.yaml", "t2m/configs/synthetic.yaml", "t2m/configs/real.yaml", "t2m/py.typed",
                "t2m/mapping/rasterizer/csrc/rasterize.cpp", "t2m/chain.py", "t2m/io/runlog.py"):
        assert rel in names, rel
    meta = next(n for n in names if n.endswith(".dist-info/METADATA"))
    text = zipfile.ZipFile(wheel).read(meta).decode()
    assert "BSD-3-Clause" in text and "License :: OSI Approved :: BSD License" in text
    assert any(n.endswith(".dist-info/licenses/LICENSE") or n.endswith(".dist-info/LICENSE") for n in names)


def test_t2m_demo_runs_from_the_installed_console_script(venv, tmp_path):
    site = subprocess.run([str(venv / "bin" / "python"), "-c",
                           "import t2m, t2m.config as c; print(t2m.__file__); print(c.DEFAULT_CONFIG)"],
                          cwd=tmp_path, env=_clean_env(), capture_output=True, text=True, check=True).stdout.split()
    assert all(Path(p).is_relative_to(venv) for p in site), site  # the wheel's t2m, not the source tree
    script = venv / "bin" / "t2m"
    assert script.is_file()
    r = subprocess.run([str(script), "demo", "--out", str(tmp_path / "demo"), "--frames", "3", "--size", "96x80",
                        "-q", "--set", "mapping.iterations=2", "--set", "mapping.iterations_first=5"],
                       cwd=tmp_path, env=_clean_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ws = tmp_path / "demo" / "ws"
    assert "ATE mm" in r.stdout and (ws / "trajectory.tum").is_file()
    log = (ws / "run.log").read_text()
    assert "t2m demo" in log.splitlines()[0] and " D t2m.pipeline: frame 2: " in log  # the run's debug detail
