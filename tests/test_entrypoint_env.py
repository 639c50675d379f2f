"""The entry point sets OMP_WAIT_POLICY (and the thread count) before torch is imported.

libgomp reads its environment once, when torch loads it; a policy set after
``import torch`` does nothing. Each case runs a fresh interpreter with an
import hook that records the environment at the moment torch's import starts,
then goes through the entry point's own import path (``t2m.cli.main``, what the
``t2m`` console script and ``python -m t2m`` import) and builds the parser,
which imports every stage module.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from t2m import _env

ROOT = Path(__file__).resolve().parents[1]

# Recorded at the first `import torch`; then the entry point is imported and used.
_PROBE = r"""
import importlib.abc, json, os, sys
seen = {}
class Probe(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name == "torch" and not seen:
            seen.update(policy=os.environ.get("OMP_WAIT_POLICY"), threads=os.environ.get("OMP_NUM_THREADS"))
        return None
sys.meta_path.insert(0, Probe())
import t2m, t2m._env
after_t2m = "torch" in sys.modules
ENTRY
import torch
print(json.dumps({"seen": seen, "after_t2m": after_t2m, "torch_threads": torch.get_num_threads()}))
"""


def _run(entry: str, env_extra: dict[str, str], drop: tuple[str, ...] = ()) -> dict:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS", _env.THREADS_VAR) + drop}
    env.update(env_extra)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    proc = subprocess.run([sys.executable, "-c", _PROBE.replace("ENTRY", entry)], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1])


ENTRY_MAIN = "from t2m.cli.main import build_parser, main\nbuild_parser()"


def test_console_script_sets_passive_before_torch():
    r = _run(ENTRY_MAIN, {})
    assert r["after_t2m"] is False  # `import t2m` must not pull torch in (it would come first)
    assert r["seen"]["policy"] == "PASSIVE"
    assert r["seen"]["threads"] == str(_env.usable_cpus())
    assert r["torch_threads"] == _env.usable_cpus()


def test_python_dash_m_t2m_sets_passive_before_torch():
    """``python -m t2m --version`` (t2m/__main__.py, run as __main__; the parser imports every stage)."""
    entry = ("import contextlib, io, runpy\nsys.argv = ['t2m', '--version']\nbuf = io.StringIO()\n"
             "with contextlib.redirect_stdout(buf):\n"
             "    try:\n        runpy.run_module('t2m', run_name='__main__')\n"
             "    except SystemExit as e:\n        assert e.code in (0, None), e.code\n"
             "assert buf.getvalue().startswith('t2m '), buf.getvalue()")
    r = _run(entry, {})
    assert r["seen"]["policy"] == "PASSIVE"


# The lighter cases import only the package that applies the settings (t2m.cli), not every stage.
ENTRY_CLI = "import t2m.cli"


def test_user_settings_are_kept():
    r = _run(ENTRY_CLI, {"OMP_WAIT_POLICY": "ACTIVE", "OMP_NUM_THREADS": "1", _env.THREADS_VAR: "2"})
    assert r["seen"] == {"policy": "ACTIVE", "threads": "1"}
    assert r["torch_threads"] == 1


def test_t2m_threads_sets_the_count():
    r = _run(ENTRY_CLI, {_env.THREADS_VAR: "1"})
    assert r["seen"] == {"policy": "PASSIVE", "threads": "1"}
    assert r["torch_threads"] == 1


def test_library_import_changes_nothing():
    """``import t2m.mapping.rasterizer`` (library use, imports torch) leaves the environment alone."""
    r = _run("import t2m.mapping.rasterizer", {})
    assert r["seen"] == {"policy": None, "threads": None}


def test_configure_openmp_rules(tmp_path):
    env: dict[str, str] = {}
    got = _env.configure_openmp(env)
    assert env["OMP_WAIT_POLICY"] == "PASSIVE" and got["source"] == "auto"
    assert int(env["OMP_NUM_THREADS"]) == _env.usable_cpus() >= 1
    env = {_env.THREADS_VAR: "0"}  # invalid: ignored, automatic count
    assert _env.configure_openmp(env)["source"] == "auto"
    env = {"OMP_WAIT_POLICY": "active", "OMP_NUM_THREADS": "3"}
    assert _env.configure_openmp(env) == {"OMP_WAIT_POLICY": "active", "OMP_NUM_THREADS": "3", "source": "user"}


@pytest.mark.parametrize("text, want", [("max 100000", None), ("150000 100000", 2), ("50000 100000", 1),
                                        ("garbage", None)])
def test_cgroup_quota_caps_the_count(tmp_path, text, want):
    f = tmp_path / "cpu.max"
    f.write_text(text + "\n")
    assert _env._cgroup_quota(str(f)) == want
    n = _env.usable_cpus(str(f))
    assert n >= 1 and (want is None or n <= want)


class _FakeLibc:
    """mallopt recorder: returns 1 (success) like glibc for accepted values."""

    def __init__(self, result: int = 1):
        self.calls, self.result = [], result

    def mallopt(self, param: int, value: int) -> int:
        self.calls.append((param, value))
        return self.result


def test_configure_malloc_rules():
    libc = _FakeLibc()
    assert _env.configure_malloc({}, libc) == {"applied": True, "why": "mallopt"}
    assert libc.calls == [(-3, _env.MMAP_THRESHOLD), (-1, _env.TRIM_THRESHOLD)]
    for var in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "GLIBC_TUNABLES"):
        libc = _FakeLibc()
        got = _env.configure_malloc({var: "1"}, libc)
        assert got["applied"] is False and var in got["why"] and libc.calls == []
    libc = _FakeLibc()
    assert _env.configure_malloc({"T2M_MALLOC": "0"}, libc)["applied"] is False and libc.calls == []
    assert _env.configure_malloc({}, _FakeLibc(result=0))["applied"] is False
    assert _env.configure_malloc({}, object()) == {"applied": False, "why": "no mallopt"}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's allocator")
def test_entry_point_keeps_freed_image_buffers_in_the_heap():
    """Through the entry point, freeing and reallocating eight 4 MB buffers costs no page faults (glibc's
    defaults trim the freed heap top and fault the pages in again on the next write); T2M_MALLOC=0 keeps
    the faults."""
    code = r"""
import resource, json
import t2m.cli
import numpy as np
def step():  # a mapper iteration's pattern: several image-sized buffers live at once, then freed
    bufs = [np.ones(1 << 20, np.float32) for _ in range(8)]
    del bufs
for _ in range(3):
    step()
f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(20):
    step()
print(json.dumps({"faults": resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0, "malloc": t2m.cli.MALLOC}))
"""
    out = {}
    for tag, extra in (("tuned", {}), ("off", {"T2M_MALLOC": "0"})):
        env = {k: v for k, v in os.environ.items() if k not in _env._MALLOC_VARS + ("T2M_MALLOC",)}
        env.update(extra, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        proc = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr
        out[tag] = json.loads(proc.stdout.strip().splitlines()[-1])
    if not out["tuned"]["malloc"]["applied"]:
        pytest.skip(f"allocator not tuned here: {out['tuned']['malloc']['why']}")
    assert out["tuned"]["faults"] < 100
    assert out["off"]["faults"] > 20 * 1000  # 20 steps x 8 buffers x 1024 pages, most of them
