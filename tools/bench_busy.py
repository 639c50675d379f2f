#!/usr/bin/env python
"""`t2m run` idle and beside a CPU hog, with the entry point's OpenMP policy and without it (issue 11).

Writes a small synthetic sequence (``t2m synth``'s default scene, cached under
``--out``), then runs the ``t2m`` command line on it (``python -m t2m run``, a
fresh process each time) in four settings:

- ``passive, idle`` / ``passive, hog``: the entry point as shipped; it sets
  ``OMP_WAIT_POLICY=PASSIVE`` before torch loads (``t2m/_env.py``);
- ``spin, idle`` / ``spin, hog``: the same command started through a launcher
  that imports torch *before* ``t2m.cli`` (what every ``t2m`` did before issue
  11), so libgomp starts with its default policy: idle threads spin.

"hog" is a Python busy loop (``while True: pass``) in its own process, pinned
to one of the CPUs this process may use (the last one), started before and
killed after the run. Reported per setting: the median seconds per frame of
the run's summary (``total`` and ``mapping``), its wall time, and the ratio
hog / idle for each policy. The settings run one after the other, ``--repeats``
rounds, interleaved; a shared machine's own load adds to the hog, so say the
load (printed) with the figures. Prints a table, writes ``bench_busy.json``
and ``bench_busy.md``; asserts nothing.

    python tools/bench_busy.py --out /tmp/busy [--frames 10] [--size 320x256] [--repeats 1]

``--micro`` times, instead, one rasterizer iteration (``tools/bench_rasterizer.py``'s
scene and loss, 10k Gaussians at ``--size``, forward + backward) in two
processes, one started as the entry point starts (PASSIVE) and one with
torch's default policy; each alternates blocks of iterations with and without
the hog, so a drifting machine load hits both halves of the ratio alike:

    python tools/bench_busy.py --out /tmp/busy --micro [--blocks 8] [--block-iters 15]
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Imports torch first, then runs the CLI: the policy the entry point sets comes too late (the old behaviour).
SPIN_LAUNCHER = "import sys, torch; from t2m.cli.main import main; sys.exit(main(sys.argv[1:]))"
SETTINGS = (("passive", False), ("passive", True), ("spin", False), ("spin", True))


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def _start_hog() -> subprocess.Popen:
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    pin = f"import os\nos.sched_setaffinity(0, {{{cpus[-1]}}})\n" if cpus else ""
    return subprocess.Popen([sys.executable, "-c", pin + "while True:\n    pass\n"])


def _run(policy: str, hog: bool, scene: Path, ws: Path, extra: list[str]) -> dict:
    args = ["run", str(scene), "--out", str(ws), "--overwrite", "-q", *extra]
    cmd = [sys.executable, "-m", "t2m", *args] if policy == "passive" else [sys.executable, "-c", SPIN_LAUNCHER,
                                                                            *args]
    hog_proc = _start_hog() if hog else None
    try:
        time.sleep(0.5 if hog else 0.0)
        if hog_proc is not None and hog_proc.poll() is not None:
            raise SystemExit("bench_busy: the CPU hog did not start")
        load = os.getloadavg()[0]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=_env(), capture_output=True, text=True)
        wall = time.perf_counter() - t0
    finally:
        if hog_proc is not None:
            hog_proc.kill()
            hog_proc.wait()
    if proc.returncode != 0:
        raise SystemExit(f"bench_busy: {' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    summary = json.loads((ws / "metrics.json").read_text())["summary"]
    sec = summary["seconds_median"]
    return {"policy": policy, "hog": hog, "wall_s": wall, "load_at_start": load,
            "s_per_frame": sec["total"], "mapping_s_per_frame": sec["mapping"], "frames": summary["frames"],
            "psnr_mean": summary["psnr_mean"]}


def micro_worker(width: int, height: int, blocks: int, block_iters: int) -> dict:
    """Blocks of rasterizer iterations, alternately beside the hog and not; medians per block."""
    sys.path.insert(0, str(ROOT / "tools"))
    import torch
    from bench_rasterizer import make_scene

    from t2m.geometry.se3 import se3_perturb_torch
    from t2m.mapping.rasterizer import render
    params, K, T0 = make_scene(10000, width, height)
    g = torch.Generator().manual_seed(1)
    w_rgb, w_d = torch.rand(height, width, 3, generator=g), torch.rand(height, width, generator=g)

    def iteration() -> float:
        for p in params:
            p.grad = None
        t0 = time.perf_counter()
        xi = torch.zeros(6, requires_grad=True)
        out = render(*params, K, se3_perturb_torch(xi, T0), width, height, 0.5, check_inputs=False)
        ((out.rgb * w_rgb).sum() + (out.depth * w_d).sum() + out.alpha.sum()).backward()
        return time.perf_counter() - t0

    for _ in range(3):
        iteration()
    res: dict = {"idle": [], "hog": [], "threads": torch.get_num_threads()}
    for b in range(2 * blocks):
        hog = b % 2 == 1
        proc = _start_hog() if hog else None
        try:
            if proc is not None:
                time.sleep(0.3)
            res["hog" if hog else "idle"].append(1e3 * statistics.median(iteration() for _ in range(block_iters)))
        finally:
            if proc is not None:
                proc.kill()
                proc.wait()
    return res


def micro(args: argparse.Namespace) -> int:
    """Both policies' processes, one after the other; the table and JSON of the ratios."""
    w, h = (int(v) for v in args.size.split("x"))
    out = {}
    for policy in ("passive", "spin"):
        code = (f"import sys; sys.path.insert(0, {str(ROOT / 'tools')!r}); "
                + ("import t2m.cli; " if policy == "passive" else "import torch; import t2m.cli; ")
                + f"import json, bench_busy; print(json.dumps(bench_busy.micro_worker({w}, {h}, {args.blocks}, "
                  f"{args.block_iters})))")
        proc = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True, check=True)
        out[policy] = json.loads(proc.stdout.strip().splitlines()[-1])
        r = out[policy]
        print(f"{policy:>8}: idle {statistics.median(r['idle']):.1f} ms, hog {statistics.median(r['hog']):.1f} ms "
              f"per iteration ({r['threads']} threads)", flush=True)
    lines = [f"rasterizer forward + backward, 10k Gaussians {args.size}, {os.cpu_count()} CPUs, median of "
             f"{args.blocks} blocks x {args.block_iters} iterations each way, blocks alternated:", "",
             "| OpenMP wait policy | idle ms | beside a one-core hog ms | hog / idle |", "|---|---|---|---|"]
    for policy, label in (("passive", "PASSIVE (the entry point, issue 11)"), ("spin", "default: spin (before)")):
        i, hg = statistics.median(out[policy]["idle"]), statistics.median(out[policy]["hog"])
        out[policy]["ratio"] = hg / i
        lines.append(f"| {label} | {i:.1f} | {hg:.1f} | {hg / i:.2f}× |")
    lines.append(f"\nload average after: {os.getloadavg()[0]:.1f}")
    text = "\n".join(lines)
    print("\n" + text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_busy_micro.json").write_text(json.dumps(out, indent=1))
    (args.out / "bench_busy_micro.md").write_text(text + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--repeats", type=int, default=1, help="rounds over the four settings")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="passed to `t2m run --set` (repeatable)")
    ap.add_argument("--micro", action="store_true", help="time rasterizer iterations instead of `t2m run`")
    ap.add_argument("--blocks", type=int, default=8, help="--micro: blocks each way")
    ap.add_argument("--block-iters", type=int, default=15, help="--micro: iterations per block")
    args = ap.parse_args(argv)
    if args.micro:
        return micro(args)
    scene = args.out / f"scene_{args.size}_n{args.frames}"
    if not (scene / "groundtruth.txt").is_file():
        subprocess.run([sys.executable, "-m", "t2m", "synth", str(scene), "--frames", str(args.frames),
                        "--size", args.size, "-q", "--overwrite"], env=_env(), check=True)
    extra = [x for o in args.overrides for x in ("--set", o)]
    rows = []
    for rep in range(args.repeats):
        for policy, hog in SETTINGS:
            r = _run(policy, hog, scene, args.out / f"ws_{policy}_{'hog' if hog else 'idle'}", extra)
            r["round"] = rep
            rows.append(r)
            args.out.mkdir(parents=True, exist_ok=True)  # kept after every run: a long one may be cut short
            (args.out / "bench_busy_rows.json").write_text(json.dumps(rows, indent=1))
            print(f"{policy:>8} {'hog' if hog else 'idle':>4}: {r['s_per_frame']:.3f} s/frame "
                  f"(mapping {r['mapping_s_per_frame']:.3f}), wall {r['wall_s']:.0f} s, load {r['load_at_start']:.1f}",
                  flush=True)

    def med(policy: str, hog: bool, key: str = "s_per_frame") -> float:
        return statistics.median(r[key] for r in rows if r["policy"] == policy and r["hog"] == hog)

    lines = [f"`t2m run`, {args.frames} frames {args.size}, {os.cpu_count()} CPUs, {args.repeats} round(s); "
             f"median s/frame (mapping):", "",
             "| OpenMP wait policy | idle | beside a one-core hog | hog / idle |", "|---|---|---|---|"]
    ratios = {}
    for policy, label in (("passive", "PASSIVE (the entry point, issue 11)"), ("spin", "default: spin (before)")):
        ratios[policy] = med(policy, True) / med(policy, False)
        lines.append(f"| {label} | {med(policy, False):.3f} ({med(policy, False, 'mapping_s_per_frame'):.3f}) | "
                     f"{med(policy, True):.3f} ({med(policy, True, 'mapping_s_per_frame'):.3f}) | "
                     f"{ratios[policy]:.2f}× |")
    lines.append("")
    loads = ", ".join(f"{r['load_at_start']:.1f}" for r in rows)
    lines.append(f"load average at the starts: {loads}")
    text = "\n".join(lines)
    print("\n" + text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_busy.json").write_text(json.dumps({"args": {k: str(v) for k, v in vars(args).items()},
                                                          "rows": rows, "ratio_hog_idle": ratios}, indent=1))
    (args.out / "bench_busy.md").write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
