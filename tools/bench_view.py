"""What `t2m run --view` costs the run: wall time with and without the live viewer, side by side.

Writes a synthetic `tool` + `intermittent` sequence (cached under ``--out``) and
runs ``t2m run`` on it, as a subprocess, in three modes, alternated ``--repeats``
times (A B C A B C ...) so that the shared machine's load falls on all of them:

- ``plain``: ``t2m run``;
- ``view``: ``t2m run --view PORT``, no browser connected (the viewer only looks
  at the workspace's files and reloads each checkpoint);
- ``view+browser``: the same with a headless Chromium (Debian's, through
  Playwright) showing the page during the run, on the same machine: the worst
  case, since a user of an SSH tunnel runs the browser on their own machine.

Prints, per mode, the medians of the wall time, of the loop's time (the
per-frame seconds of ``metrics.json`` summed), of the **CPU seconds** of the
run and its viewer (``getrusage(RUSAGE_CHILDREN)``; with the browser's in
another column) and of the viewer alone (sampled from ``/proc``), each with its
ratio to ``plain``, and the machine's load (``os.getloadavg``); writes JSON.
Asserts nothing. On a shared machine the wall times swing with the other load
far more than by the viewer; the viewer's own CPU seconds do not, and bound
what it can take from a run that has no core to spare.

    python tools/bench_view.py --frames 40 --size 320x256 --repeats 2 --out bench_out/view
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

MODES = ("plain", "view", "view+browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _children_cpu() -> float:
    """User + system CPU seconds of this process's waited-for descendants (``getrusage(RUSAGE_CHILDREN)``)."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _viewer_cpu(ws: Path, stop: threading.Event, out: dict) -> None:
    """Sample the CPU seconds of the `t2m view WS` process of this run until ``stop`` (the last sample wins)."""
    tick = os.sysconf("SC_CLK_TCK")
    needle = f"\0view\0{ws}\0".encode()
    while not stop.is_set():
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                if needle in Path(f"/proc/{pid}/cmdline").read_bytes():
                    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
                    out["cpu_s"] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
            except OSError:
                continue
        stop.wait(0.25)


def _browse(port: int, stop: threading.Event) -> None:
    """Keep a headless Chromium on the viewer's page until ``stop``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(tempfile.mkdtemp(prefix="t2m_bench_chromium_"),
                                                   executable_path="/usr/bin/chromium", headless=True,
                                                   args=CHROMIUM_ARGS, viewport={"width": 1280, "height": 800})
        page = ctx.new_page()
        t0 = time.monotonic()
        while not stop.is_set():
            try:
                page.goto(f"http://localhost:{port}", timeout=5000)
                break
            except Exception:  # the viewer is not up yet
                if time.monotonic() - t0 > 120:
                    break
                stop.wait(1.0)
        stop.wait()
        ctx.close()


def _run(mode: str, seq: Path, ws: Path, sets: list[str]) -> dict:
    port = _free_port()
    from t2m.config import DEFAULT_CONFIG

    cmd = [sys.executable, "-m", "t2m", "run", str(seq), "--out", str(ws), "--overwrite", "-q",
           "--config", str(DEFAULT_CONFIG.parent / "synthetic.yaml")]
    for s in sets:
        cmd += ["--set", s]
    if mode != "plain":
        cmd += ["--view", str(port)]
    stop = threading.Event()
    browser = None
    if mode == "view+browser":
        browser = threading.Thread(target=_browse, args=(port, stop), daemon=True)
        browser.start()
    viewer: dict = {"cpu_s": 0.0}
    done = threading.Event()
    sampler = threading.Thread(target=_viewer_cpu, args=(ws, done, viewer), daemon=True)
    sampler.start()
    cpu0 = _children_cpu()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, stdin=subprocess.DEVNULL, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    cpu_run = _children_cpu() - cpu0  # the run and its viewer (reaped by the run)
    done.set()
    sampler.join()
    stop.set()
    if browser is not None:
        browser.join(timeout=30)
    if proc.returncode != 0:
        raise SystemExit(f"{mode}: t2m run failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    m = json.loads((ws / "metrics.json").read_text())
    loop = sum(f["seconds"].get("total", 0.0) for f in m["frames"])
    return {"mode": mode, "wall_s": wall, "loop_s": loop, "cpu_s": cpu_run, "cpu_all_s": _children_cpu() - cpu0,
            "viewer_cpu_s": viewer["cpu_s"],
            "frames": len(m["frames"]),
            "load": os.getloadavg()[0], "viewer_started": "t2m view: http://" in proc.stdout}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=40)
    p.add_argument("--size", default="320x256")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--warmup", type=int, default=1, help="1: one uncounted plain run first")
    p.add_argument("--modes", default=",".join(MODES), help="comma-separated subset of: " + ", ".join(MODES))
    p.add_argument("--set", dest="overrides", action="append", default=[], help="config overrides of the runs")
    p.add_argument("--out", default="bench_out/view")
    args = p.parse_args(argv)
    import numpy as np

    from t2m.cli.common import parse_size
    from t2m.config import DEFAULT_CONFIG, load_config
    from t2m.synthetic import write_sequence

    out = Path(args.out)
    seq = out / f"seq_{args.frames}_{args.size}_{args.seed}"
    if not (seq / "groundtruth.txt").is_file():
        cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml")
        cfg.synth.frames, cfg.synth.seed = args.frames, args.seed
        cfg.synth.width, cfg.synth.height = parse_size(args.size)
        cfg.synth.pngs = True
        write_sequence(cfg.synth, seq, overwrite=True, progress=False)
    modes = [m for m in args.modes.split(",") if m]
    rows = []
    if args.warmup:  # the first run of a fresh process tree builds / loads the rasterizer: not counted
        _run("plain", seq, out / "ws_warmup", args.overrides)
    for r in range(args.repeats):
        for mode in modes:
            row = _run(mode, seq, out / f"ws_{mode.replace('+', '_')}", args.overrides)
            row["repeat"] = r
            rows.append(row)
            print(f"  {mode:<14} repeat {r}: wall {row['wall_s']:7.2f} s, loop {row['loop_s']:7.2f} s, "
                  f"CPU {row['cpu_s']:7.2f} s (viewer {row['viewer_cpu_s']:6.2f} s; with the browser "
                  f"{row['cpu_all_s']:7.2f} s), "
                  f"load {row['load']:.2f}" + ("" if mode == "plain" or row["viewer_started"] else
                                            ", VIEWER DID NOT START"), flush=True)
    base = float(np.median([x["wall_s"] for x in rows if x["mode"] == "plain"])) if "plain" in modes else None
    base_loop = float(np.median([x["loop_s"] for x in rows if x["mode"] == "plain"])) if "plain" in modes else None
    print(f"\n{args.frames} frames {args.size}, {args.repeats} repeats (median)")
    base_cpu = float(np.median([x["cpu_s"] for x in rows if x["mode"] == "plain"])) if "plain" in modes else None
    print(f"{'mode':<14} {'wall s':>8} {'x plain':>8} {'loop s':>8} {'x plain':>8} {'CPU s':>8} {'x plain':>8} "
          f"{'CPU+browser s':>14} {'viewer CPU s':>13} {'/ run CPU':>10}")
    summary = {}
    for mode in modes:
        med = {k: float(np.median([x[k] for x in rows if x["mode"] == mode]))
               for k in ("wall_s", "loop_s", "cpu_s", "cpu_all_s", "viewer_cpu_s")}
        ratio = {f"{k}_ratio": (med[k] / b if b else None) for k, b in
                 (("wall_s", base), ("loop_s", base_loop), ("cpu_s", base_cpu), ("cpu_all_s", base_cpu))}
        summary[mode] = {**med, **ratio}
        nan = float("nan")
        print(f"{mode:<14} {med['wall_s']:8.2f} {ratio['wall_s_ratio'] or nan:8.3f} {med['loop_s']:8.2f} "
              f"{ratio['loop_s_ratio'] or nan:8.3f} {med['cpu_s']:8.2f} {ratio['cpu_s_ratio'] or nan:8.3f} "
              f"{med['cpu_all_s']:14.2f} {med['viewer_cpu_s']:13.2f} "
              f"{med['viewer_cpu_s'] / max(med['cpu_s'] - med['viewer_cpu_s'], 1e-9):10.3f}")
    record = {"frames": args.frames, "size": args.size, "repeats": args.repeats, "overrides": args.overrides,
              "cpus": os.cpu_count(), "rows": rows, "summary": summary,
              "date": time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())}
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_view.json").write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {out / 'bench_view.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
