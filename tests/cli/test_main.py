"""The `t2m` entry point: known errors are one line and exit 2, bugs keep their traceback."""

import argparse
import os
import signal
import subprocess
import sys
import time

import pytest

from t2m.cli import main as cli_main
from t2m.errors import CalibrationError


def _parser_running(fn):
    parser = argparse.ArgumentParser(prog="t2m")
    parser.set_defaults(_run=fn, verbose=False, quiet=True)
    return lambda: parser


def test_t2m_error_is_one_line_and_exit_2(monkeypatch, capsys):
    def boom(args):
        raise CalibrationError("seq/StereoCalibration.ini: [StereoRight] is missing key T_2")

    monkeypatch.setattr(cli_main, "build_parser", _parser_running(boom))
    assert cli_main.main([]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["t2m: error: seq/StereoCalibration.ini: [StereoRight] is missing key T_2"]


def test_a_closed_stdout_pipe_is_exit_141_without_a_traceback(tmp_path):
    # `t2m odometry ... | head -1`: head exits after the first line, the next print meets a closed pipe
    script = tmp_path / "chatty.py"
    script.write_text(
        "import argparse, sys\n"
        "from t2m.cli import main as m\n"
        "def run(args):\n"
        "    for _ in range(100_000):\n"
        "        print('line ' * 20)\n"
        "def build():\n"
        "    p = argparse.ArgumentParser()\n"
        "    p.set_defaults(_run=run, verbose=False, quiet=True)\n"
        "    return p\n"
        "m.build_parser = build\n"
        "sys.exit(m.main([]))\n")
    proc = subprocess.run(f"{sys.executable} {script} | head -1; exit ${{PIPESTATUS[0]}}", shell=True,
                          capture_output=True, text=True, timeout=120, executable="/bin/bash")
    assert proc.stdout.startswith("line ") and proc.returncode == 141, proc
    assert "Traceback" not in proc.stderr and "BrokenPipeError" not in proc.stderr, proc.stderr


def test_other_exceptions_are_bugs_and_propagate(monkeypatch):
    def bug(args):
        raise KeyError("not a user error")

    monkeypatch.setattr(cli_main, "build_parser", _parser_running(bug))
    with pytest.raises(KeyError):
        cli_main.main([])


def test_every_stage_has_help_and_version():
    out = subprocess.run([sys.executable, "-m", "t2m.cli.main", "--version"], capture_output=True, text=True)
    assert out.returncode == 0 and out.stdout.startswith("t2m ")
    parser = cli_main.build_parser()
    for name in cli_main.STAGES:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([name, "--help"])
        assert exc.value.code == 0


def test_unknown_command_is_usage_error():
    out = subprocess.run([sys.executable, "-m", "t2m.cli.main", "frobnicate"], capture_output=True, text=True)
    assert out.returncode == 2 and "invalid choice" in out.stderr and "Traceback" not in out.stderr


@pytest.mark.parametrize(
    "argv, message",
    [
        (["run", "DATA", "--out", "WS", "--start", "abc"],
         "t2m: error: run: argument --start: invalid int value: 'abc' (see `t2m run --help`)"),
        (["perturb", "p.txt", "--level", "medium", "--out", "o.txt"],
         "t2m: error: perturb: argument --level: invalid choice: 'medium' (choose from 'light', 'heavy')"),
        (["eval", "WS", "--depth-unit", "cm"],
         "t2m: error: eval: argument --depth-unit: invalid choice: 'cm' (choose from 'mm', 'm')"),
    ],
)
def test_argparse_errors_are_one_line_exit_2(capsys, argv, message):
    # Issue 16.17: not argparse's usage block.
    with pytest.raises(SystemExit) as exc:
        cli_main.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(message), err


def test_ctrl_c_while_the_parser_is_built_is_exit_130(monkeypatch, capsys):
    # Issue 16.6: a KeyboardInterrupt during start-up (imports of the stage modules) is no traceback.
    def interrupted():
        raise KeyboardInterrupt

    monkeypatch.setattr(cli_main, "build_parser", interrupted)
    assert cli_main.main(["run"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["t2m: interrupted"]


def test_sigterm_cleans_up_like_ctrl_c_and_exits_143(monkeypatch, capsys):
    # Issue 16.6: SIGTERM (timeout, docker stop, SLURM) runs the same clean-up as Ctrl-C.
    cleaned = []

    def slow(args):
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
            return 0
        finally:
            cleaned.append(True)

    before = signal.getsignal(signal.SIGTERM)
    monkeypatch.setattr(cli_main, "build_parser", _parser_running(slow))
    t0 = time.monotonic()
    assert cli_main.main([]) == 143
    assert time.monotonic() - t0 < 4 and cleaned == [True]
    assert capsys.readouterr().err.strip().splitlines() == ["t2m: terminated (SIGTERM)"]
    assert signal.getsignal(signal.SIGTERM) is before  # restored for the caller


def test_sigterm_in_a_real_process_is_exit_143():
    code = ("import os, signal, time\nfrom t2m.cli import main as m\nimport argparse\n"
            "p = argparse.ArgumentParser(); p.set_defaults(_run=lambda a: (os.kill(os.getpid(), signal.SIGTERM), "
            "time.sleep(5)), verbose=False, quiet=True)\nm.build_parser = lambda: p\nraise SystemExit(m.main([]))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 143 and out.stderr.strip() == "t2m: terminated (SIGTERM)", out.stderr
