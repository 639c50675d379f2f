"""Soak test of `t2m run`: a long synthetic sequence, RSS and seconds per frame over the run.

Writes a 160×128 synthetic sequence (cached under ``--out``), runs the online
loop on it (the code of ``t2m run``, in this process) and samples the resident
set size every ``--every`` frames. Prints a table (frame, RSS MiB, median
seconds per frame over the last window) and the two figures of the goal: RSS
flat after warm-up (≤ 1.5 GB; the process's peak RSS from ``getrusage`` too) and
the per-frame time near the last frame within 1.2× of that near frame
``--early`` (default 100; medians over ``--every`` frames), for the loop's
per-frame time and the mapper's. The load average at the start and the end
is printed beside them. Writes JSON. Asserts nothing.

    python tools/bench_soak.py --frames 1000 --out bench_out
    python tools/bench_soak.py --frames 300 --size 320x256 --early 50 --out bench_out   # issue 11's figure
    python tools/bench_soak.py --frames 1000 --set mapping.iterations=4 --out bench_out   # faster
    OMP_WAIT_POLICY=PASSIVE python tools/bench_soak.py --threads 1 ...   # on a shared machine
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np


def rss_mib() -> float:
    """The current resident set size of this process in MiB (Linux /proc; peak RSS elsewhere)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=1000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", default="160x128")
    p.add_argument("--every", type=int, default=50, help="sample RSS every this many frames")
    p.add_argument("--early", type=int, default=100, help="the early frame of the time ratio (default 100)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's own)")
    p.add_argument("--set", dest="overrides", action="append", default=[], help="extra config overrides")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if args.threads:
        import torch

        torch.set_num_threads(args.threads)
    from t2m.config import DEFAULT_CONFIG, load_config
    from t2m.pipeline import Pipeline
    from t2m.synthetic import write_sequence

    synth_yaml = DEFAULT_CONFIG.parent / "synthetic.yaml"
    w, h = map(int, args.size.lower().split("x"))
    out = Path(args.out) / f"soak_s{args.seed}_n{args.frames}_{w}x{h}"
    seq = out / "scene"
    if not _complete(seq, args.frames):
        c = load_config(synth_yaml)
        c.synth.frames, c.synth.seed, c.synth.width, c.synth.height = args.frames, args.seed, w, h
        write_sequence(c.synth, seq, overwrite=True, progress=False)
    cfg = load_config(synth_yaml, args.overrides)
    samples: list[dict] = []
    seconds: list[float] = []
    mapping: list[float] = []
    t_start = time.perf_counter()
    load_start = os.getloadavg()[0]

    def on_frame(rec) -> None:
        seconds.append(float(rec.seconds.get("total", 0.0)))
        mapping.append(float(rec.seconds.get("mapping", 0.0)))
        n = len(seconds)
        if n % args.every == 0 or n == 1:
            window = seconds[-args.every:]
            samples.append({"frame": n, "rss_mib": rss_mib(), "s_per_frame_median": float(np.median(window)),
                            "n_gaussians": int(rec.n_gaussians), "wall_s": time.perf_counter() - t_start})
            s = samples[-1]
            print(f"{s['frame']:6d} {s['rss_mib']:9.1f} {s['s_per_frame_median']:9.3f} {s['n_gaussians']:8d} "
                  f"{s['wall_s']:8.0f}", file=sys.stderr, flush=True)

    print(f"{'frame':>6} {'RSS MiB':>9} {'s/frame':>9} {'Gauss':>8} {'wall s':>8}", file=sys.stderr)
    ws = out / "ws"
    Pipeline(seq, ws, cfg, overwrite=True).run(on_frame=on_frame)
    rss_end = rss_mib()
    result = _figures(samples, seconds, args.every, rss_end, args.early)
    m = _figures(samples, mapping, args.every, rss_end, args.early)
    result.update(mapping_early=m["s_early"], mapping_late=m["s_late"], mapping_ratio=m["time_ratio"],
                  peak_rss_mib=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  load_start=load_start, load_end=os.getloadavg()[0], wall_s=time.perf_counter() - t_start)
    print(f"\nt2m run soak: {args.frames} synthetic frames {args.size}, seed {args.seed}, "
          f"overrides {args.overrides or 'none'}")
    print(f"{'frame':>6} {'RSS MiB':>9} {'s/frame':>9} {'Gaussians':>10}")
    for s in samples:
        print(f"{s['frame']:6d} {s['rss_mib']:9.1f} {s['s_per_frame_median']:9.3f} {s['n_gaussians']:10d}")
    print(f"RSS after warm-up (frame {result['warm_frame']}): {result['rss_warm_mib']:.1f} MiB, "
          f"max later {result['rss_max_mib']:.1f} MiB, after export {rss_end:.1f} MiB "
          f"(growth {result['rss_growth_mib']:+.1f} MiB; goal flat, <= 1536 MiB)")
    print(f"s/frame near frame {result['early_frame']}: {result['s_early']:.3f}, near frame "
          f"{result['late_frame']}: {result['s_late']:.3f} (ratio {result['time_ratio']:.2f}; goal <= 1.2); "
          f"mapping {result['mapping_early']:.3f} -> {result['mapping_late']:.3f} "
          f"(ratio {result['mapping_ratio']:.2f})")
    print(f"peak RSS {result['peak_rss_mib']:.0f} MiB; load average {result['load_start']:.1f} at the start, "
          f"{result['load_end']:.1f} at the end; wall {result['wall_s']:.0f} s")
    path = out / "bench_soak.json"
    path.write_text(json.dumps({"args": vars(args), "samples": samples, "seconds": seconds, "mapping": mapping,
                                **result}, indent=1))
    print(f"\nwrote {path}")
    return 0


def _complete(seq: Path, frames: int) -> bool:
    """Whether the cached sequence is there whole (an interrupted write leaves groundtruth.txt without frames)."""
    from t2m.errors import T2MError
    from t2m.io.sources import open_sequence

    if not (seq / "groundtruth.txt").is_file():
        return False
    try:
        with open_sequence(seq) as src:
            return len(src) == frames
    except T2MError:
        return False


def _figures(samples: list[dict], seconds: list[float], every: int, rss_end: float, early: int = 100) -> dict:
    """The goal's figures: RSS after warm-up vs later, median s/frame near frame ``early`` vs the last frame."""
    warm = next((s for s in samples if s["frame"] >= 2 * every), samples[-1])
    later = [s["rss_mib"] for s in samples if s["frame"] >= warm["frame"]]
    early_frame = min(early, len(seconds))
    early = float(np.median(seconds[max(1, early_frame - every):early_frame] or seconds[:1]))
    late = float(np.median(seconds[-every:]))
    return {"warm_frame": warm["frame"], "rss_warm_mib": warm["rss_mib"], "rss_max_mib": max(later),
            "rss_growth_mib": max(later) - warm["rss_mib"], "rss_end_mib": rss_end,
            "early_frame": early_frame, "late_frame": len(seconds), "s_early": early, "s_late": late,
            "time_ratio": late / early if early > 0 else float("nan")}


if __name__ == "__main__":
    sys.exit(main())
