"""Stop signals end every t2m process cleanly, whatever native library it loaded (docs/reliability.md).

The real-process tests run a stage that holds a workspace lock and has aligned one frame with the
pycolmap sampler (``import pycolmap`` installs glog's stack-dump handler on SIGTERM), then sends
itself the signal: the exit code, the one line and the released lock are checked.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from t2m.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[2]

# A stage that locks WS, aligns two point sets with pycolmap's RANSAC (as the front end's first aligned
# frame does), then receives SIG and sleeps; the clean-up must run and the lock go.
STAGE = """
import argparse, os, signal, sys, time
import numpy as np
from t2m.cli import main as m
from t2m.cli.common import locked_workspace

def stage(args):
    with locked_workspace(sys.argv[1]):
        from t2m.geometry.align import estimate_rigid_robust
        rng = np.random.default_rng(0)
        P = rng.normal(size=(40, 3))
        estimate_rigid_robust(P, P + [0.01, 0.0, 0.0], threshold=0.01, sampler="pycolmap")
        assert "pycolmap" in sys.modules
        os.kill(os.getpid(), signal.SIG{sig})
        time.sleep(20)
    return 0

p = argparse.ArgumentParser()
p.set_defaults(_run=stage, verbose=False, quiet=True)
m.build_parser = lambda: p
raise SystemExit(m.main([]))
"""


def _run_stage(tmp_path: Path, sig: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.run([sys.executable, "-c", STAGE.replace("{sig}", sig), str(tmp_path / "ws")],
                          capture_output=True, text=True, timeout=120, env=env)


@pytest.mark.parametrize("sig, code, line", [("TERM", 143, "t2m: terminated (SIGTERM)"),
                                             ("INT", 130, "t2m: interrupted"),
                                             ("HUP", 129, "t2m: terminated (SIGHUP)")])
def test_stop_signals_are_clean_with_pycolmap_loaded(tmp_path, sig, code, line):
    out = _run_stage(tmp_path, sig)
    assert out.returncode == code and out.stderr.strip() == line, (out.returncode, out.stderr[-2000:])
    assert not (tmp_path / "ws" / ".t2m.lock").exists()  # the clean-up ran: the lock is released


def test_import_native_gives_the_stop_signals_back_to_python():
    code = ("import ctypes, signal\n"
            "libc = ctypes.CDLL(None)\n"
            "class SA(ctypes.Structure):\n"
            "    _fields_ = [('h', ctypes.c_void_p), ('m', ctypes.c_ulong * 16), ('f', ctypes.c_int), "
            "('r', ctypes.c_void_p)]\n"
            "def handler(s):\n"
            "    sa = SA(); libc.sigaction(s, None, ctypes.byref(sa)); return sa.h\n"
            "signal.signal(signal.SIGTERM, lambda *a: None)\n"
            "python_one = handler(signal.SIGTERM)\n"
            "from t2m.signals import import_native\n"
            "import_native('pycolmap')\n"
            "print(handler(signal.SIGTERM) == python_one, handler(signal.SIGSEGV) != 0)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env=dict(os.environ, PYTHONPATH=str(ROOT)))
    # SIGTERM is Python's again; the crash signals keep the library's dump handler
    assert out.stdout.split() == ["True", "True"], out.stderr[-2000:]


def _parser_running(fn):
    def build():
        import argparse

        p = argparse.ArgumentParser()
        p.set_defaults(_run=fn, verbose=False, quiet=True)
        return p

    return build


@pytest.mark.parametrize("stop, code, line", [(KeyboardInterrupt(), 130, "t2m: interrupted"),
                                              (cli_main.Terminated(signal.SIGTERM), 143,
                                               "t2m: terminated (SIGTERM)")])
def test_an_interrupt_a_library_turned_into_an_import_error_is_still_the_interrupt(monkeypatch, capsys, stop, code,
                                                                                   line):
    # pybind11 modules (open3d) raise "ImportError: initialization failed" from a Ctrl-C during their import
    def importing(args):
        try:
            raise stop
        except KeyboardInterrupt as exc:
            raise ImportError("initialization failed") from exc

    monkeypatch.setattr(cli_main, "build_parser", _parser_running(importing))
    assert cli_main.main([]) == code
    assert capsys.readouterr().err.strip().splitlines() == [line]


def test_an_import_error_of_its_own_is_still_a_bug(monkeypatch):
    def broken(args):
        raise ImportError("no module named x")

    monkeypatch.setattr(cli_main, "build_parser", _parser_running(broken))
    with pytest.raises(ImportError, match="no module named x"):
        cli_main.main([])


def test_the_stop_handlers_are_restored_for_the_caller(monkeypatch):
    before = {s: signal.getsignal(s) for s in cli_main.TERMINATING}
    monkeypatch.setattr(cli_main, "build_parser", _parser_running(lambda a: 0))
    assert cli_main.main([]) == 0
    assert {s: signal.getsignal(s) for s in cli_main.TERMINATING} == before


def test_a_signal_the_caller_ignores_stays_ignored(monkeypatch):
    # `nohup t2m run ...` ignores SIGHUP so that the run outlives the terminal: t2m keeps it so
    seen = {}

    def stage(args):
        seen["hup"] = signal.getsignal(signal.SIGHUP)
        return 0

    previous = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    try:
        monkeypatch.setattr(cli_main, "build_parser", _parser_running(stage))
        assert cli_main.main([]) == 0
        assert seen["hup"] == signal.SIG_IGN and signal.getsignal(signal.SIGHUP) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, previous)
