"""The `t2m` entry point: known errors are one line and exit 2, bugs keep their traceback."""

import argparse
import subprocess
import sys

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
