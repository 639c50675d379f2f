"""Throughput of `t2m batch` on a local Ray against the same runs one after another, and Ray's cost per cell.

Eight small runs (four synthetic scenes x two settings, each `t2m run` +
`t2m eval` through the cell's subprocess, ``t2m.cli.batch_cell``), measured side by
side in one invocation:

* **sequential**: each cell's subprocess started one after another, with every
  core's threads (what one runs on a laptop without the batch);
* **batch**: the same manifest through ``t2m.batch.run_batch`` on a local Ray of
  ``--cpus`` CPUs (default 2), one cell per CPU, one thread each; its wall time
  includes starting Ray.

Ray's overhead per cell is measured apart, on cells that do nothing (a launcher
that exits at once): their wall time through Ray against the same run directly,
and the time ``ray.init`` takes. Prints a table, writes JSON (``--out``). The
machine's load (``uptime``) is written with it: on a shared machine the ratio is
what to read, not the seconds. Asserts nothing.

    python tools/bench_batch.py --out bench_out/batch
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

SCENES = (("breathing", "moving", 0), ("tool", "intermittent", 1), ("none", "moving", 2), ("tool", "moving", 3))
SETTINGS = {"full": [], "rigid": ["mapping.no_deformation=true"]}
FAST = ["mapping.iterations=3", "mapping.iterations_first=20", "mapping.pose_iterations=2"]


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return f"loadavg {os.getloadavg()}"


def _scenes(out: Path, frames: int, size: tuple[int, int]) -> Path:
    from t2m.config import DEFAULT_CONFIG, SynthConfig
    from t2m.synthetic import write_sequence

    seqs = []
    for deform, motion, seed in SCENES:
        seq = out / "scenes" / f"{deform}_{motion}_s{seed}_n{frames}"
        if not (seq / "groundtruth.txt").is_file():
            write_sequence(SynthConfig(frames=frames, width=size[0], height=size[1], seed=seed, deform=deform,
                                       motion=motion, pngs=True), seq, overwrite=True, progress=False)
        seqs.append({"path": str(seq), "gt": str(seq)})
    path = out / "manifest.yaml"
    path.write_text(json.dumps({"config": str(DEFAULT_CONFIG.parent / "synthetic.yaml"), "set": FAST,
                                "sequences": seqs, "settings": SETTINGS}, indent=1))
    return path


def _sequential(manifest, out: Path) -> tuple[float, list[float]]:
    """Each cell's subprocess one after another, all cores' threads; returns (wall, per-cell seconds)."""
    from t2m.batch.cell import thread_env
    from t2m.batch.engine import cell_spec
    from t2m.batch.manifest import plan_cells

    threads = os.cpu_count() or 1
    per = []
    t0 = time.perf_counter()
    for c in plan_cells(manifest):
        spec = cell_spec(c, out, threads, "cpu")
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "t2m.cli.batch_cell", json.dumps(spec)], check=True,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=thread_env(threads))
        per.append(time.perf_counter() - t)
    return time.perf_counter() - t0, per


def _overhead(ray, n: int, out: Path) -> dict:
    """No-op cells: through Ray (a running instance) and directly; seconds per cell."""
    from t2m.batch.cell import run_cell

    noop = [sys.executable, "-c", "pass"]
    specs = [{"key": f"noop/{i}/s0", "ws": str(out / "noop" / str(i)), "data": str(out), "prior_level": "none",
              "prior_source": None, "gt": None, "threads": 1, "seed": 0} for i in range(n)]
    t0 = time.perf_counter()
    for s in specs:
        run_cell(s, "direct", noop)
    direct = (time.perf_counter() - t0) / n
    task = ray.remote(run_cell).options(num_cpus=1)
    ray.get(task.remote(specs[0], "warm", noop))  # the workers exist after the real batch; warm one anyway
    t0 = time.perf_counter()
    ray.get([task.remote(s, "ray", noop) for s in specs])
    via_ray = (time.perf_counter() - t0) / n
    return {"noop_cells": n, "direct_s_per_cell": direct, "ray_s_per_cell_wall": via_ray,
            "ray_s_per_cell_busy": via_ray * int(ray.cluster_resources().get("CPU", 1))}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--frames", type=int, default=6)
    p.add_argument("--size", default="96x80")
    p.add_argument("--cpus", type=int, default=2, help="CPUs of the local Ray (default 2)")
    p.add_argument("--noop", type=int, default=16, help="no-op cells for the overhead (default 16)")
    p.add_argument("--out", default="bench_out/batch")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    import ray

    from t2m.batch import BatchOptions, load_manifest, run_batch

    out = Path(args.out).absolute()
    out.mkdir(parents=True, exist_ok=True)
    w, h = map(int, args.size.lower().split("x"))
    manifest = load_manifest(_scenes(out, args.frames, (w, h)))
    load_before = _uptime()
    seq_wall, seq_cells = _sequential(manifest, out / "sequential")

    import shutil

    shutil.rmtree(out / "ray", ignore_errors=True)
    t0 = time.perf_counter()
    ray.init(num_cpus=args.cpus, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    init_s = time.perf_counter() - t0
    try:
        res = run_batch(manifest, out / "ray", BatchOptions())
        batch_wall = time.perf_counter() - t0
        over = _overhead(ray, args.noop, out)
    finally:
        ray.shutdown()
    load_after = _uptime()
    n = len(res.cells)
    rows = [("sequential (one after another, %d threads)" % (os.cpu_count() or 1), seq_wall, n / seq_wall * 60),
            (f"t2m batch, local Ray {args.cpus} CPUs (incl. ray.init)", batch_wall, n / batch_wall * 60),
            (f"t2m batch, local Ray {args.cpus} CPUs (excl. ray.init)", batch_wall - init_s,
             n / (batch_wall - init_s) * 60)]
    print(f"{n} cells ({len(SCENES)} scenes x {len(SETTINGS)} settings, {args.frames} frames {args.size}); "
          f"failed: {len(res.failed)}")
    print(f"load before: {load_before}\nload after:  {load_after}\n")
    print(f"| {'mode':<52} | wall s | cells/min | speed-up |\n|{'-' * 54}|--------|-----------|----------|")
    for name, wall, rate in rows:
        print(f"| {name:<52} | {wall:6.1f} | {rate:9.2f} | {seq_wall / wall:7.2f}x |")
    print(f"\nray.init: {init_s:.1f} s; no-op cell: {over['direct_s_per_cell'] * 1e3:.0f} ms directly, "
          f"{over['ray_s_per_cell_busy'] * 1e3:.0f} ms of a CPU through Ray "
          f"({over['ray_s_per_cell_wall'] * 1e3:.0f} ms wall with {args.cpus} in parallel); "
          f"median sequential cell {sorted(seq_cells)[len(seq_cells) // 2]:.1f} s")
    record = {"cells": n, "frames": args.frames, "size": args.size, "cpus": args.cpus, "failed": res.failed,
              "sequential_wall_s": seq_wall, "sequential_cell_s": seq_cells, "batch_wall_s": batch_wall,
              "ray_init_s": init_s, "speedup": seq_wall / batch_wall,
              "speedup_excl_init": seq_wall / (batch_wall - init_s), "overhead": over,
              "batch_cells": res.done, "load_before": load_before, "load_after": load_after,
              "machine": f"{platform.platform()}, {os.cpu_count()} cores", "python": platform.python_version(),
              "ray": ray.__version__, "command": "python tools/bench_batch.py " + " ".join(argv or sys.argv[1:])}
    (out / "bench_batch.json").write_text(json.dumps(record, indent=1, default=str))
    print(f"wrote {out / 'bench_batch.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
