"""One small synthetic run shared by the report, viewer and browser tests (made once per session)."""

from __future__ import annotations

from pathlib import Path

import pytest

from t2m.config import DEFAULT_CONFIG, SynthConfig

#: Frames of the run: static 0-3, moving 4-7, static 8-11 (intermittent camera, segments of 4).
N = 12
FAST = ["mapping.iterations=6", "mapping.iterations_first=40", "mapping.pose_iterations=3",
        "run.checkpoint_every=4", "mapping.max_gaussians=4000", "run.mesh_voxel=0.002",
        "run.save_render_depth=true"]


@pytest.fixture(scope="session")
def fast_sets() -> list[str]:
    """The ``--set`` overrides of the shared run (a quick mapper)."""
    return list(FAST)


@pytest.fixture(scope="session")
def run_ws(tmp_path_factory) -> Path:
    """``root/seq`` (with ground truth) and ``root/ws``, the workspace of ``t2m run`` on it."""
    from t2m.cli.main import main
    from t2m.synthetic import write_sequence

    root = tmp_path_factory.mktemp("t2m_viz")
    write_sequence(SynthConfig(frames=N, width=128, height=96, seed=1, deform="tool", motion="intermittent",
                               segment_frames=4, pngs=True), root / "seq", progress=False)
    argv = ["run", str(root / "seq"), "--out", str(root / "ws"), "--config",
            str(DEFAULT_CONFIG.parent / "synthetic.yaml"), "-q", "--device", "cpu"]
    for s in FAST:
        argv += ["--set", s]
    assert main(argv) == 0
    return root / "ws"


#: The system browser (Debian's `chromium`, installed by tools/setup_env.sh); Playwright never downloads one.
CHROMIUM = Path("/usr/bin/chromium")
#: Headless flags: no GPU (WebGL through SwiftShader), nothing fetched from the network by the browser itself.
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="session")
def browser(tmp_path_factory):
    """A headless Chromium driven by Playwright, with a fresh profile (skipped, saying why, without one)."""
    try:
        from playwright.sync_api import Error, sync_playwright
    except ImportError:
        pytest.skip("playwright is not installed (pip install 't2m[viz]'; tools/setup_env.sh installs it)")
    if not CHROMIUM.is_file():
        pytest.skip(f"{CHROMIUM} not found: install Debian's chromium (tools/setup_env.sh does as root: "
                    "apt-get install chromium chromium-driver)")
    with sync_playwright() as p:
        try:
            ctx = p.chromium.launch_persistent_context(str(tmp_path_factory.mktemp("chromium_profile")),
                                                       executable_path=str(CHROMIUM), headless=True,
                                                       args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 800})
        except Error as exc:
            pytest.skip(f"{CHROMIUM} does not start headless here ({str(exc).splitlines()[0]})")
        yield ctx
        ctx.close()
