"""The t2m exception hierarchy.

Every error that a user can cause (a missing file, a malformed calibration, an
argument of the wrong shape) is a :class:`T2MError`. The CLI turns one into a
single line ``t2m: error: <message>`` and exit code 2; any other exception is a
bug and keeps its traceback.
"""

from __future__ import annotations

from pathlib import Path


class T2MError(Exception):
    """Base class of every error t2m raises on purpose."""


class InputError(T2MError, ValueError):
    """A function argument or an input file does not meet its contract."""


class CalibrationError(InputError):
    """A calibration file is missing, incomplete or inconsistent."""


class SequenceError(InputError):
    """A frame source is malformed (odd video height, frame count mismatch, ...)."""


class TrajectoryError(InputError):
    """A pose file cannot be parsed (wrong column count, bad number, ...)."""


class ConfigError(InputError):
    """A configuration file or override is invalid."""


class DegenerateError(T2MError):
    """A geometric estimate is undefined for this input (e.g. collinear points).

    Callers that can recover (the odometry falls back to the motion prior) catch
    it; it is never turned into a silent identity.
    """


def file_error(cls: type[T2MError], path: str | Path, problem: str) -> T2MError:
    """Build ``cls("<path>: <problem>")`` so every file error names its file."""
    return cls(f"{path}: {problem}")
