"""WS/run.log: what was printed plus t2m's debug detail, the console's level untouched, removed at the end."""

from __future__ import annotations

import logging

import pytest

from t2m.errors import InputError
from t2m.io.runlog import workspace_log


def test_the_log_holds_prints_and_debug_detail(tmp_path, capsys):
    root = logging.getLogger()
    n_handlers, level = len(root.handlers), root.level
    ws = tmp_path / "ws"
    with workspace_log(ws, "t2m run DATA --out WS") as path:
        print("t2m run: 3 frames")
        logging.getLogger("t2m.pipeline").debug("frame %d: detail", 2)
        logging.getLogger("t2m.pipeline").warning("frame %d: depth invalid", 1)
        logging.getLogger("matplotlib.font_manager").debug("chatty")
    text = path.read_text()
    assert path == ws / "run.log"
    assert "t2m run DATA --out WS" in text.splitlines()[0]
    assert "t2m run: 3 frames" in text and "frame 2: detail" in text and "frame 1: depth invalid" in text
    assert "chatty" not in text  # other libraries' debug records stay out
    assert " D t2m.pipeline: frame 2: detail" in text and "Z " in text.splitlines()[0]  # UTC stamps
    out, err = capsys.readouterr()
    assert out == "t2m run: 3 frames\n"  # still printed, once
    assert "frame 2: detail" not in err  # the console did not turn to DEBUG
    assert len(root.handlers) == n_handlers and root.level == level  # removed at the end
    logging.getLogger("t2m.pipeline").warning("after")
    assert "after" not in path.read_text()


def test_errors_are_logged_and_every_run_appends(tmp_path):
    ws = tmp_path / "ws"
    with pytest.raises(InputError):
        with workspace_log(ws, "first"):
            raise InputError("data/x.png: not found")
    assert "t2m: error: data/x.png: not found" in (ws / "run.log").read_text()
    with workspace_log(ws, "second"):
        pass
    assert "first" in (ws / "run.log").read_text() and "second" in (ws / "run.log").read_text()
    with workspace_log(ws, "third"):  # a refused fresh run must not erase the log of the run that is there
        pass
    text = (ws / "run.log").read_text()
    assert text.index("first") < text.index("second") < text.index("third")
    (tmp_path / "file").write_text("")
    with pytest.raises(InputError, match="run log"):
        with workspace_log(tmp_path / "file" / "ws", "x"):
            pass
