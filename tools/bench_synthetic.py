"""Benchmark the synthetic renderer: seconds per stereo frame, with and without writing.

For each size it builds a :class:`~t2m.synthetic.scene.SyntheticScene`
(``deform=tool``, ``motion=intermittent``), renders ``--frames`` frames with the
GT tracks (the median of the per-frame times is "render"), then runs
:func:`~t2m.synthetic.writer.write_sequence` on the same configuration into a
temporary folder ("write": its wall time after the scene set-up, per frame:
render + noise + mp4 encoding + PNG/NPY ground truth). Prints a table and
writes ``OUT/bench_synthetic.json`` and ``OUT/bench_synthetic.md``. Never
asserts timings.

    .venv/bin/python tools/bench_synthetic.py --frames 10 --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from t2m import __version__
from t2m.config import SynthConfig
from t2m.io.workspace import atomic_write_text
from t2m.synthetic.scene import SyntheticScene
from t2m.synthetic.writer import write_sequence

DEFAULT_SIZES = ("160x128", "320x256", "640x512")


def bench_size(width: int, height: int, frames: int, seed: int) -> dict:
    cfg = SynthConfig(frames=frames, width=width, height=height, deform="tool", motion="intermittent", seed=seed)
    t0 = time.perf_counter()
    scene = SyntheticScene(cfg)
    setup_s = time.perf_counter() - t0
    times = []
    for t in range(frames):
        t1 = time.perf_counter()
        scene.render(t, tracks=True)
        times.append(time.perf_counter() - t1)
    with tempfile.TemporaryDirectory(prefix="t2m_bench_") as tmp:
        res = write_sequence(cfg, Path(tmp) / "seq", progress=False)
    write_per_frame = (res.seconds - res.setup_seconds) / frames
    render_med = statistics.median(times)
    return {
        "size": f"{width}x{height}",
        "frames": frames,
        "setup_s": setup_s,
        "triangles": int(len(scene.triangles)),
        "texture": list(scene.texture.shape[:2][::-1]),
        "render_median_s": render_med,
        "render_fps": 1.0 / render_med if render_med > 0 else None,
        "write_mean_s": write_per_frame,
        "write_fps": 1.0 / write_per_frame if write_per_frame > 0 else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=10, help="frames rendered per size (default 10)")
    ap.add_argument("--sizes", nargs="+", default=list(DEFAULT_SIZES), metavar="WxH")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="bench_out", help="folder for bench_synthetic.json/.md (default bench_out/)")
    args = ap.parse_args(argv)

    rows = []
    for size in args.sizes:
        w, h = (int(v) for v in size.lower().split("x"))
        rows.append(bench_size(w, h, args.frames, args.seed))
        print(f"  {size}: done", file=sys.stderr)

    header = "| size | triangles | set-up s | render s/frame (median) | render fps | write s/frame | write fps |"
    lines = [header, "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(
            f"| {r['size']} | {r['triangles']} | {r['setup_s']:.2f} | {r['render_median_s']:.3f} | "
            f"{r['render_fps']:.1f} | {r['write_mean_s']:.3f} | {r['write_fps']:.1f} |"
        )
    env = {
        "t2m_version": __version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cpus": os.cpu_count(),
        "frames": args.frames,
        "scene": "deform=tool, motion=intermittent, tracks included; one stereo frame = left + right",
    }
    table = "\n".join(lines)
    print(table)
    out = Path(args.out)
    atomic_write_text(out / "bench_synthetic.json", json.dumps({"env": env, "results": rows}, indent=2) + "\n")
    atomic_write_text(
        out / "bench_synthetic.md",
        f"# Synthetic renderer benchmark\n\n{env['cpus']} CPUs, {args.frames} frames per size, {env['scene']}.\n\n"
        + table
        + "\n",
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
