"""Online speed of the default `t2m run`, the synchronous loop against async mapping, side by side.

For each processing size (320×256 and 640×512 by default) and each mode
(``sync``, the defaults, and ``run.mapping_mode=async``), one `t2m run` of a
synthetic `tool` + `intermittent` scene with the default configuration in a
subprocess of its own (its peak RSS alone). Per run: the median seconds per
frame of the loop (for async the front end's critical path, its waits for the
mapper included), the loop's wall time per frame (first frame and the worker's
drain included, exports not), the first frame's time (front end + mapping),
the ratio of the median per-frame time over the last 50 frames to that over
frames 1–50 (with ≥ 100 frames), the frames the mapper mapped, PSNR / SSIM of
the renders (`t2m eval`), ATE, peak RSS and the load average before and after.

``--psnr`` adds the Table 1 comparison: PSNR of ``sync`` and ``async`` without a
prior on the four sequences of `tools/reproduce.py` (with its mapping
overrides, as Table 1 has them). Writes JSON and prints the markdown section
that `tools/reproduce.py --online` puts into docs/benchmarks.md. Asserts nothing.

    python tools/bench_online.py --frames 300 --frames-large 60 --out bench_out
    python tools/bench_online.py --frames 40 --frames-large 20 --sizes 320x256 --out bench_out   # quicker
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

MODES = {"sync": [], "async": ["run.mapping_mode=async"]}

_CODE = """
import json, os, resource, sys, time
from t2m.config import DEFAULT_CONFIG, load_config
from t2m.eval.evaluate import evaluate_workspace
from t2m.pipeline import Pipeline
seq, ws, overrides = sys.argv[1], sys.argv[2], json.loads(sys.argv[3])
cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml", overrides)
last = {}
def on_frame(rec):
    last["t"] = time.perf_counter()
t0 = time.perf_counter()
s = Pipeline(seq, ws, cfg, overwrite=True).run(on_frame=on_frame)
ev = evaluate_workspace(ws, seq)
s["loop_s"] = last.get("t", t0) - t0
s["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
s["images"], s["trajectory"] = ev.get("images", {}), ev["trajectory"]
print("RESULT" + json.dumps(s, default=float))
"""


def scene(out: Path, frames: int, size: tuple[int, int], seed: int = 0, **extra) -> Path:
    """A cached synthetic sequence (tool + intermittent unless ``extra`` says otherwise)."""
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    tag = "_".join(f"{k}-{v}" for k, v in sorted(extra.items()))
    seq = out / "sequences" / f"online_s{seed}_n{frames}_{size[0]}x{size[1]}{'_' + tag if tag else ''}"
    if not (seq / "groundtruth.txt").is_file():
        write_sequence(SynthConfig(frames=frames, width=size[0], height=size[1], seed=seed, pngs=True, **extra),
                       seq, overwrite=True, progress=False)
    return seq


def one_run(seq: Path, ws: Path, overrides: list[str]) -> dict:
    """`t2m run` in a subprocess; the figures of one row."""
    load = os.getloadavg()[0]
    res = subprocess.run([sys.executable, "-c", _CODE, str(seq), str(ws), json.dumps(overrides)],
                         capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"run failed ({res.returncode}): {res.stderr[-2000:]}")
    s = json.loads([x for x in res.stdout.splitlines() if x.startswith("RESULT")][-1][6:])
    frames = json.loads((ws / "metrics.json").read_text())["frames"]
    total = np.array([f["seconds"].get("total", 0.0) for f in frames])
    f0 = frames[0]["seconds"]
    first = f0.get("read", 0) + f0.get("depth", 0) + f0.get("frontend", 0) + f0.get("mapping", 0)
    ratio = float(np.median(total[-50:]) / np.median(total[1:50])) if len(total) >= 100 else float("nan")
    return {"overrides": overrides, "frames": len(frames), "s_frame": float(np.median(total[1:])),
            "wall_s_frame": s["loop_s"] / max(1, len(frames)), "first_s": first, "ratio_late_early": ratio,
            "mapped": s.get("async", {}).get("keyframes", len(frames)), "psnr": s["images"].get("psnr_mean_db"),
            "ssim": s["images"].get("ssim_mean"), "ate_mm": s["trajectory"]["ate_rmse_mm"],
            "peak_rss_mb": s["peak_rss_mb"], "n_gaussians": s.get("n_gaussians"), "load_before": load,
            "load_after": os.getloadavg()[0]}


def speed_rows(out: Path, sizes: list[tuple[int, int]], frames: dict, extra: list[str]) -> list[dict]:
    rows = []
    for size in sizes:
        n = frames[size]
        seq = scene(out, n, size)
        for mode, sets in MODES.items():
            r = one_run(seq, out / "ws" / f"{size[0]}x{size[1]}_{mode}", sets + extra)
            rows.append({"size": f"{size[0]}x{size[1]}", "mode": mode, **r})
            print(f"done: {size} {mode}: {r['s_frame']:.3f} s/frame (load {r['load_before']:.1f})", file=sys.stderr)
    return rows


def psnr_rows(out: Path, frames: int, size: tuple[int, int], speed: list[str]) -> list[dict]:
    """Table 1's PSNR without a prior, per sequence of tools/reproduce.py, sync against async."""
    from reproduce import SUITE

    rows = []
    for name, extra in SUITE.items():
        extra = dict(extra)
        if name == "tool, long static":
            extra["segment_frames"] = max(frames // 2, 2)
        seq = scene(out, frames, size, **extra)
        row = {"sequence": name}
        for mode, sets in MODES.items():
            r = one_run(seq, out / "ws" / f"t1_{seq.name}_{mode}", speed + sets)
            row[mode] = r
            print(f"done: {name} {mode}: PSNR {r['psnr']:.2f}", file=sys.stderr)
        rows.append(row)
    return rows


def section(meta: dict, rows: list[dict], t1: list[dict]) -> list[str]:
    """The markdown of docs/benchmarks.md's "Online speed"."""
    doc = ["## Online speed — the default `t2m run`, sync against async mapping", "",
           f"Generated by `{meta['command']}` on {meta['date']} ({meta['machine']}); the load average is "
           "that of the shared machine before / after each run (timings under load are noisy: compare rows of "
           "one size, run side by side). **Defaults** (`configs/synthetic.yaml`: only the gate's τ), except "
           "`run.mapping_mode` in the async rows" + (f" and {meta['extra']}" if meta["extra"] else "") + ". "
           "s/frame: median per-frame time of the loop (async: the front end's critical path, waits included); "
           "wall: the loop's wall time per frame (first frame, drain included); late/early: median s/frame of "
           "the last 50 frames over frames 1–50.", "",
           "| size | frames | mode | s/frame | wall s/frame | first frame s | late/early | mapped | PSNR dB | "
           "ATE mm | peak RSS MB | Gaussians | load |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        doc.append(f"| {r['size']} | {r['frames']} | {r['mode']} | {r['s_frame']:.3f} | {r['wall_s_frame']:.3f} | "
                   f"{r['first_s']:.1f} | {r['ratio_late_early']:.2f} | {r['mapped']} | {r['psnr']:.2f} | "
                   f"{r['ate_mm']:.3f} | {r['peak_rss_mb']:.0f} | {r['n_gaussians']} | "
                   f"{r['load_before']:.1f} / {r['load_after']:.1f} |")
    if t1:
        doc += ["", f"Table 1 (no prior), PSNR dB of sync against async, {meta['t1']}:", "",
                "| sequence | sync | async | async − sync | mapped (async) |", "|---|---|---|---|---|"]
        for r in t1:
            s, a = r["sync"]["psnr"], r["async"]["psnr"]
            doc.append(f"| {r['sequence']} | {s:.2f} | {a:.2f} | {a - s:+.2f} | {r['async']['mapped']} of "
                       f"{r['async']['frames']} |")
    return doc + [""]


def parse_size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=300, help="frames at 320x256 and below")
    p.add_argument("--frames-large", type=int, default=60, help="frames above 320x256")
    p.add_argument("--sizes", nargs="+", default=["320x256", "640x512"])
    p.add_argument("--psnr", action="store_true", help="also Table 1's PSNR, sync against async")
    p.add_argument("--psnr-frames", type=int, default=60)
    p.add_argument("--set", dest="overrides", action="append", default=[], help="extra overrides (every run)")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    out = Path(args.out) / "online"
    sizes = [parse_size(s) for s in args.sizes]
    frames = {s: args.frames if s[0] * s[1] <= 320 * 256 else args.frames_large for s in sizes}
    t0 = time.time()
    rows = speed_rows(out, sizes, frames, args.overrides)
    t1 = []
    speed = []
    if args.psnr:
        from reproduce import SPEED

        speed = SPEED["full"]
        t1 = psnr_rows(out, args.psnr_frames, (320, 256), speed + args.overrides)
    meta = {"command": "python tools/bench_online.py " + " ".join(argv if argv is not None else sys.argv[1:]),
            "date": time.strftime("%Y-%m-%d"), "machine": f"{os.cpu_count()} cores",
            "extra": ", ".join(f"`{x}`" for x in args.overrides), "minutes": round((time.time() - t0) / 60, 1),
            "t1": f"{args.psnr_frames} frames at 320x256, seed 0, Table 1's mapping overrides {speed}"}
    doc = section(meta, rows, t1)
    (out / "bench_online.json").write_text(json.dumps({"meta": meta, "rows": rows, "t1": t1}, indent=1,
                                                      default=float))
    (out / "online.md").write_text("\n".join(doc))
    print("\n".join(doc))
    print(f"wrote {out / 'bench_online.json'} and {out / 'online.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
