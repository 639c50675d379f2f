"""Property-based fuzzing of the parsers (issue 16): each input parses or raises a T2MError, never anything else.

Deterministic (``derandomize=True``) and small (``max_examples``) so the suite stays fast; the
strategies mutate valid files (a value replaced by a random token, a line dropped or duplicated,
bytes cut off) as well as generating free text, so most examples reach deep into each parser.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from t2m.config import Config, load_config  # noqa: E402
from t2m.errors import T2MError  # noqa: E402
from t2m.geometry.rig import make_calibration  # noqa: E402
from t2m.io.calibration import (  # noqa: E402
    read_opencv_calibration,
    read_stereomis_ini,
    write_opencv_calibration,
    write_stereomis_ini,
)
from t2m.io.sources import read_mask  # noqa: E402
from t2m.io.trajectory import read_kitti, read_pose_prior, read_trajectory, read_tum  # noqa: E402

FUZZ = settings(max_examples=40, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

# Tokens a careless or hostile file holds in place of a number.
TOKENS = st.one_of(
    st.sampled_from(["", "nan", "inf", "-inf", "1e300", "-1e300", "1e-300", "0", "-0", "-1", "1e30", "abc", "0x10",
                     "1_000", "  ", "[1, 2]", "{a: 1}", "~", "true", "null", "2.5", "1e23", "9" * 40, "é", "\x00"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(min_value=-(2**70), max_value=2**70).map(str),
    st.text(max_size=12),
)


def _mutate(text: str, data) -> str:
    """A valid file's text with a few random edits: tokens replaced, lines dropped / duplicated / cut."""
    lines = text.splitlines()
    for _ in range(data.draw(st.integers(0, 4))):
        if not lines:
            break
        k = data.draw(st.integers(0, len(lines) - 1))
        action = data.draw(st.sampled_from(["value", "drop", "dup", "cut", "garbage"]))
        if action == "value":
            sep = ":" if ":" in lines[k] else "=" if "=" in lines[k] else " "
            head = lines[k].split(sep, 1)[0] if sep in lines[k] else lines[k]
            lines[k] = f"{head}{sep} {data.draw(TOKENS)}"
        elif action == "drop":
            del lines[k]
        elif action == "dup":
            lines.insert(k, lines[k])
        elif action == "cut":
            lines[k] = lines[k][: data.draw(st.integers(0, len(lines[k])))]
        else:
            lines[k] = data.draw(st.text(max_size=30))
    return "\n".join(lines) + ("\n" if data.draw(st.booleans()) else "")


def _parses_or_t2m_error(fn, *args) -> None:
    try:
        fn(*args)
    except T2MError:
        pass


def _write(folder: str, name: str, content: str | bytes) -> Path:
    p = Path(folder) / name
    if isinstance(content, bytes):
        p.write_bytes(content)
    else:
        p.write_text(content, encoding="utf-8", errors="surrogatepass")
    return p


def _valid_texts() -> dict[str, str]:
    with tempfile.TemporaryDirectory() as d:
        calib = make_calibration((64, 48), fx=50.0, baseline=0.004)
        write_stereomis_ini(Path(d) / "c.ini", calib)
        write_opencv_calibration(Path(d) / "c.yaml", calib)
        return {"ini": (Path(d) / "c.ini").read_text(), "yaml": (Path(d) / "c.yaml").read_text()}


VALID = _valid_texts()
TUM = "# timestamp tx ty tz qx qy qz qw\n" + "".join(f"{i} 0.001 0 {0.002 * i} 0 0 0 1\n" for i in range(4))
KITTI = "".join("1 0 0 0.001 0 1 0 0 0 0 1 0.002\n" for _ in range(3))
CONFIG = "gate:\n  tau: 0.38\n  min_tracks: 10\ndepth:\n  min_depth: 0.03\n  wls: true\nmapping:\n  iterations: 30\n"


@FUZZ
@given(st.data())
def test_stereomis_ini(data):
    with tempfile.TemporaryDirectory() as d:
        text = _mutate(VALID["ini"], data) if data.draw(st.booleans()) else data.draw(st.text(max_size=200))
        _parses_or_t2m_error(read_stereomis_ini, _write(d, "c.ini", text))


@FUZZ
@given(st.data())
def test_opencv_yaml(data):
    with tempfile.TemporaryDirectory() as d:
        text = _mutate(VALID["yaml"], data)
        if not data.draw(st.integers(0, 4)):
            text = "%YAML:1.0\n" + data.draw(st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126),
                                                       max_size=120))
        _parses_or_t2m_error(read_opencv_calibration, _write(d, "c.yaml", text))


@FUZZ
@given(st.data())
def test_tum_kitti_and_priors(data):
    with tempfile.TemporaryDirectory() as d:
        tum = _write(d, "t.txt", _mutate(TUM, data))
        kitti = _write(d, "k.txt", _mutate(KITTI, data))
        _parses_or_t2m_error(read_tum, tum)
        _parses_or_t2m_error(read_kitti, kitti)
        _parses_or_t2m_error(read_trajectory, tum)
        _parses_or_t2m_error(read_pose_prior, tum, range(data.draw(st.integers(0, 5))), data.draw(st.integers(1, 6)))


@FUZZ
@given(st.data())
def test_config_yaml(data):
    with tempfile.TemporaryDirectory() as d:
        if data.draw(st.booleans()):
            content: str | bytes = _mutate(CONFIG, data)
        else:
            content = data.draw(st.binary(max_size=80))
        _parses_or_t2m_error(load_config, _write(d, "c.yaml", content))


SET_KEYS = st.sampled_from([f"{s}.{f}" for s, sec in Config().to_dict().items() for f in sec] + ["gate", "a.b",
                                                                                                   "gate.tau.x", ""])


@FUZZ
@given(SET_KEYS, TOKENS, st.sampled_from(["=", "", "=="]))
def test_set_overrides(key, value, sep):
    _parses_or_t2m_error(load_config, None, [f"{key}{sep}{value}"])


@FUZZ
@given(st.data())
def test_masks(data):
    with tempfile.TemporaryDirectory() as d:
        kind = data.draw(st.sampled_from(["png", "bytes", "cut"]))
        shape = (data.draw(st.integers(1, 8)), data.draw(st.integers(1, 8)))
        channels = data.draw(st.sampled_from([None, 3, 4]))
        dtype = data.draw(st.sampled_from([np.uint8, np.uint16]))
        img = np.asarray(data.draw(st.lists(st.integers(0, 255), min_size=1, max_size=1))[0] *
                         np.ones(shape + ((channels,) if channels else ()), dtype))
        png = cv2.imencode(".png", img)[1].tobytes()
        content = {"png": png, "bytes": data.draw(st.binary(max_size=64)),
                   "cut": png[: data.draw(st.integers(0, len(png)))]}[kind]
        _parses_or_t2m_error(read_mask, _write(d, "m.png", content))
