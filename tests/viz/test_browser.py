"""`t2m view` and `t2m report` in a real browser: headless Chromium (Debian's) driven by Playwright.

Set ``T2M_UPDATE_SCREENSHOTS=1`` to copy the screenshots these tests take into
``docs/figures/`` (``viewer.png``, ``report.jpg``: docs/viewer.md and the README show them).
"""

from __future__ import annotations

import io
import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from t2m.viz.report import FIGURES, write_report

DOCS_FIGURES = Path(__file__).resolve().parents[2] / "docs" / "figures"
#: Console errors the viewer's page is allowed: viser 1.1's Gaussian-splat node logs this one in Chromium for
#: any splat scene (50 random Gaussians and no t2m code give it too); nothing else may appear.
KNOWN_VISER_ERRORS = ("THREE.BufferGeometry.computeBoundingSphere(): Computed radius is NaN",)
WAIT_S = 60.0


def _console(page) -> list[str]:
    errors: list[str] = []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(f"page error: {e}"))
    return errors


def _keep_screenshot(path: Path, name: str) -> None:
    if os.environ.get("T2M_UPDATE_SCREENSHOTS") == "1":
        DOCS_FIGURES.mkdir(parents=True, exist_ok=True)
        shutil.copy2(path, DOCS_FIGURES / name)


def _png_array(data: bytes) -> np.ndarray:
    import cv2

    return cv2.imdecode(np.frombuffer(io.BytesIO(data).getvalue(), np.uint8), cv2.IMREAD_COLOR).astype(np.int16)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_report_page_in_chromium(run_ws, browser, tmp_path):
    out = tmp_path / "report.html"
    write_report(run_ws, out)
    page = browser.new_page()
    errors = _console(page)
    fetched: list[str] = []
    page.on("request", lambda r: fetched.append(r.url))
    page.goto(out.as_uri())
    page.wait_for_load_state("load")
    figs = page.evaluate("""() => [...document.querySelectorAll('figure[data-figure]')].map(f => ({
        name: f.dataset.figure, missing: f.classList.contains('missing'),
        images: [...f.querySelectorAll('img')].map(i => i.complete && i.naturalWidth > 0 && i.naturalHeight > 0)}))""")
    assert [f["name"] for f in figs] == list(FIGURES)
    for f in figs:
        assert not f["missing"] and f["images"] and all(f["images"]), f
    assert len(next(f for f in figs if f["name"] == "strips")["images"]) == 4 * 3  # 2 best + 2 worst, 3 tiles
    assert errors == []
    assert all(u.startswith(("file:", "data:")) for u in fetched), fetched  # nothing from the network
    shot = tmp_path / "report.jpg"  # the whole page: a JPEG is a fifth of the PNG
    page.set_viewport_size({"width": 1100, "height": 900})
    page.screenshot(path=str(shot), full_page=True, type="jpeg", quality=80)
    assert _png_array(shot.read_bytes()).std() > 10
    _keep_screenshot(shot, "report.jpg")
    page.close()


def _canvas(page) -> np.ndarray:
    return _png_array(page.locator("canvas").last.screenshot())


def _wait(cond, what: str, timeout: float = WAIT_S) -> None:
    t0 = time.monotonic()
    while not cond():
        if time.monotonic() - t0 > timeout:
            raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.25)


def test_viewer_in_chromium_draws_the_map_and_the_slider_moves_it(run_ws, browser, tmp_path):
    from t2m.viz.viewer import MapViewer

    viewer = MapViewer(run_ws, port=_free_port(), poll_s=0.5)
    stop = threading.Event()
    serving = threading.Thread(target=viewer.serve, kwargs={"stop": stop}, daemon=True)
    serving.start()
    page = browser.new_page()
    try:
        errors = _console(page)
        page.goto(viewer.url)
        blank = lambda: _canvas(page).std(axis=(0, 1)).max() < 5  # noqa: E731
        _wait(lambda: not blank(), "the canvas to draw")
        _wait(lambda: len(np.unique(_canvas(page).reshape(-1, 3), axis=0)) > 500, "the splats to draw")
        page.wait_for_timeout(1500)  # let the splats' sort settle
        before = _canvas(page)
        assert viewer._shown == 11
        number = page.locator("input.mantine-NumberInput-input")
        assert number.input_value() == "11"
        number.fill("4")
        number.press("Enter")
        _wait(lambda: viewer._shown == 4, "the viewer to show frame 4")
        page.wait_for_timeout(2500)
        after = _canvas(page)
        changed = np.abs(after - before).max(axis=2) > 30
        assert changed.mean() > 0.002, f"{changed.mean():.4%} of the canvas changed"
        assert [e for e in errors if not e.startswith(KNOWN_VISER_ERRORS)] == []
        shot = tmp_path / "viewer.png"
        close = page.locator("button.mantine-Notification-closeButton")  # the headless-only "software WebGL" note
        for i in range(close.count()):
            close.nth(i).click()
        page.wait_for_timeout(800)
        page.screenshot(path=str(shot))
        _keep_screenshot(shot, "viewer.png")
    finally:
        page.close()
        stop.set()
        serving.join(timeout=10)
        viewer.close()


@pytest.fixture(autouse=True)
def _no_proxy(monkeypatch):
    """The page talks to 127.0.0.1 only: no proxy in between."""
    for k in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(k, raising=False)


def test_viewer_follows_a_workspace_being_written(run_ws, browser, tmp_path):
    """A page opened before the run's files exist says what is missing, then shows the map once they appear."""
    from t2m.viz.viewer import MapViewer

    ws = tmp_path / "ws"
    ws.mkdir()
    viewer = MapViewer(ws, port=_free_port(), poll_s=0.3)
    stop = threading.Event()
    serving = threading.Thread(target=viewer.serve, kwargs={"stop": stop}, daemon=True)
    serving.start()
    page = browser.new_page()
    try:
        errors = _console(page)
        page.goto(viewer.url)
        page.get_by_text("no checkpoint yet", exact=False).first.wait_for(timeout=WAIT_S * 1000)
        empty = len(np.unique(_canvas(page).reshape(-1, 3), axis=0))
        for name in ("rectification.json", "config.yaml", "gate.csv", "metrics.json", "trajectory.tum"):
            shutil.copy2(run_ws / name, ws / name)
        (ws / "checkpoint").mkdir()
        shutil.copy2(run_ws / "checkpoint" / "state.pt", ws / "checkpoint" / "state.pt")
        _wait(lambda: viewer._shown == 11, "the viewer to load the checkpoint")
        _wait(lambda: len(np.unique(_canvas(page).reshape(-1, 3), axis=0)) > max(500, 4 * empty),
              "the splats to draw")
        page.get_by_text("checkpoint of frame 11", exact=False).first.wait_for(timeout=WAIT_S * 1000)
        assert [e for e in errors if not e.startswith(KNOWN_VISER_ERRORS)] == []
    finally:
        page.close()
        stop.set()
        serving.join(timeout=10)
        viewer.close()
