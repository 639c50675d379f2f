#!/usr/bin/env python
"""Benchmark the Gaussian rasterizer: forward + backward, both backends side by side.

For every N in --gaussians and every size in --sizes it times one full mapper
iteration — ``render`` (projection, binning, compositing) plus ``backward()``
of a loss on colour, depth and alpha down to means, quaternions, log-scales,
opacity logits, colours and an se(3) pose increment δξ (``T_c_w = exp(δξ^)
T_c_w0``) — and reports the median over --reps runs after --warmup runs.

Each (backend, N, size) case runs in its own subprocess, so the reported peak
memory (``ru_maxrss``, resident set) belongs to that case alone; "base" is the
resident set after importing torch and building the scene, before rendering.
The reference backend is skipped (and marked so) where its estimated autograd
memory exceeds --ref-max-gb or its projected time exceeds --ref-max-s.

The two CPU variants, ``cpu`` (fused C++ projection) and ``cpu_torchproj``
(the torch projection the cpu backend used before issue 11), run in one
process with their iterations interleaved, so that a changing load on a shared
machine hits both alike; their peak memory is that process's. Each timed process
sets glibc's allocator thresholds as the ``t2m`` entry point does
(``t2m._env.configure_malloc``; ``T2M_MALLOC=0`` in the environment: glibc's defaults).

The scene: Gaussians uniform in the camera frustum at depth 2–6 m, scales
log-uniform in [0.01, 0.06] m (about 1–8 px at 320×256), random rotations,
opacity logits N(0.5, 1), colours uniform; fx = fy = 0.8·width. It does not
assert anything about timings (these machines are shared and noisy).

Example:
    python tools/bench_rasterizer.py --out bench/rasterizer
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

# Bytes of autograd state per padded (pixel, pair) element of the reference
# backend, measured (float32): used to skip cases that would not fit.
REF_BYTES_PER_ELEMENT = 110
# Reference cost per padded element, forward + backward, seconds (2 cores).
REF_SECONDS_PER_ELEMENT = 6e-8


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def make_scene(n: int, width: int, height: int, seed: int = 0):
    import torch
    g = torch.Generator().manual_seed(seed)
    fx = 0.8 * width
    K = torch.tensor([[fx, 0.0, (width - 1) / 2], [0.0, fx, (height - 1) / 2], [0.0, 0.0, 1.0]])
    z = 2.0 + 4.0 * torch.rand(n, generator=g)
    x = (torch.rand(n, generator=g) - 0.5) * z * width / fx
    y = (torch.rand(n, generator=g) - 0.5) * z * height / fx
    T_c_w0 = torch.eye(4)
    T_c_w0[:3, 3] = torch.tensor([0.02, -0.01, 0.05])
    means = torch.stack([x, y, z], 1) - T_c_w0[:3, 3]
    quats = torch.randn(n, 4, generator=g)
    log_scales = torch.log(torch.tensor(0.01)) + torch.rand(n, 3, generator=g) * float(
        torch.log(torch.tensor(6.0)))
    logits = 0.5 + torch.randn(n, generator=g)
    colors = torch.rand(n, 3, generator=g)
    params = [t.requires_grad_() for t in (means, quats, log_scales, logits, colors)]
    return params, K, T_c_w0


def padded_elements(n: int, width: int, height: int) -> tuple[int, int, float]:
    """(reference's padded element count, pairs, mean list length per tile)."""
    import torch
    from t2m.mapping.rasterizer import TILE_SIZE, bin_gaussians, project_gaussians
    from t2m.mapping.rasterizer.reference import DEFAULT_MAX_ELEMENTS
    (means, quats, log_scales, logits, _), K, T = make_scene(n, width, height)
    with torch.no_grad():
        proj = project_gaussians(means, quats, log_scales, logits, K, T, width, height, 0.01)
        bins = bin_gaussians(proj.depth, proj.radii, proj.rect, width, height)
    counts = (bins.offsets[1:] - bins.offsets[:-1]).long()
    cs = torch.sort(counts, descending=True).values.tolist()
    P = TILE_SIZE * TILE_SIZE
    total, i = 0, 0
    while i < len(cs) and cs[i] > 0:
        m = max(1, min(len(cs) - i, DEFAULT_MAX_ELEMENTS // (P * cs[i])))
        total += m * P * cs[i]
        i += m
    return total, bins.n_pairs, float(counts.float().mean())


# "cpu_torchproj": the cpu backend with the torch projection (~60 autograd ops; before issue 11);
# "cpu" uses the fused C++ projection. Both are timed in one process, iterations interleaved, so a
# changing load hits them alike.
CPU_VARIANTS = ("cpu", "cpu_torchproj")


def worker(backend: str, n: int, width: int, height: int, reps: int, warmup: int) -> dict:
    """Time ``backend`` ("reference", or a "+"-joined list of CPU_VARIANTS timed interleaved)."""
    from t2m._env import configure_malloc
    malloc = configure_malloc()  # as the t2m entry point (docs/rasterizer.md, "Page faults"); T2M_MALLOC=0: off
    import torch
    from t2m.geometry.se3 import se3_perturb_torch
    from t2m.mapping import rasterizer as rz
    from t2m.mapping.rasterizer import cpu_backend_available, render
    variants = backend.split("+")
    t0 = time.perf_counter()
    if any(v in CPU_VARIANTS for v in variants) and not cpu_backend_available():
        return {v: {"error": "cpu backend unavailable"} for v in variants}
    load_s = time.perf_counter() - t0
    params, K, T0 = make_scene(n, width, height)
    g = torch.Generator().manual_seed(1)
    w_rgb = torch.rand(height, width, 3, generator=g)
    w_d = torch.rand(height, width, generator=g)
    base_mb = _rss_mb()
    times = {v: [] for v in variants}
    fwd_times = {v: [] for v in variants}
    cpu_times = {v: [] for v in variants}
    stats: dict = {}
    for it in range(warmup + reps):
        for v in variants:
            rz._FUSED_PROJECTION["on"] = v != "cpu_torchproj"
            for p in params:
                p.grad = None
            xi = torch.zeros(6, requires_grad=True)
            t_start, c_start = time.perf_counter(), time.process_time()
            T_c_w = se3_perturb_torch(xi, T0)  # as the mapper's pose (Mapper._pose)
            out = render(*params, K, T_c_w, width, height, 0.5, backend="cpu" if v in CPU_VARIANTS else v,
                         check_inputs=False)
            loss = (out.rgb * w_rgb).sum() + (out.depth * w_d).sum() + out.alpha.sum()
            t_fwd = time.perf_counter()
            loss.backward()
            t_end, c_end = time.perf_counter(), time.process_time()
            if it >= warmup:
                times[v].append(t_end - t_start)
                cpu_times[v].append(c_end - c_start)
                fwd_times[v].append(t_fwd - t_start)
            if it == 0 and not stats:
                stats = {"n_pairs": out.n_pairs, "backend_used": out.backend,
                         "mean_alpha": float(out.alpha.mean()),
                         "visible": int(out.visible.sum())}
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    return {v: {"median_ms": 1e3 * statistics.median(times[v]), "min_ms": 1e3 * min(times[v]),
                "fwd_median_ms": 1e3 * statistics.median(fwd_times[v]),
                "bwd_median_ms": 1e3 * (statistics.median(times[v]) - statistics.median(fwd_times[v])),
                "cpu_time_median_ms": 1e3 * statistics.median(cpu_times[v]),
                "reps": reps, "peak_rss_mb": peak_mb, "base_rss_mb": base_mb, "ext_load_s": load_s,
                "threads": torch.get_num_threads(), "malloc_tuned": malloc["applied"], **stats} for v in variants}


def run_case(args, backend: str, n: int, width: int, height: int, reps: int) -> dict:
    cmd = [sys.executable, __file__, "--worker", backend, str(n), f"{width}x{height}",
           str(reps), str(args.warmup)]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    if args.omp_wait_policy != "inherit":
        env["OMP_WAIT_POLICY"] = args.omp_wait_policy.upper()
    if args.threads:
        env["OMP_NUM_THREADS"] = str(args.threads)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=args.case_timeout)
    if proc.returncode != 0:
        err = {"error": (proc.stderr.strip().splitlines() or ["failed"])[-1]}
        return {v: err for v in backend.split("+")} if "+" in backend else err
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    return out if "+" in backend else out[backend]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaussians", default="10000,100000", help="comma-separated N values")
    ap.add_argument("--sizes", default="160x128,320x256,640x512", help="comma-separated WxH")
    ap.add_argument("--backends", default="cpu,cpu_torchproj,reference",
                    help="cpu (fused C++ projection), cpu_torchproj (torch projection, before issue 11), "
                         "reference")
    ap.add_argument("--threads", type=int, default=None, help="OMP_NUM_THREADS of the timed processes")
    ap.add_argument("--reps", type=int, default=9, help="timed iterations per case")
    ap.add_argument("--ref-reps", type=int, default=3, help="timed iterations, reference")
    ap.add_argument("--warmup", type=int, default=2)
    ap.add_argument("--ref-max-gb", type=float, default=3.0,
                    help="skip the reference where its estimated memory exceeds this")
    ap.add_argument("--ref-max-s", type=float, default=10.0,
                    help="skip the reference where one iteration would take longer")
    ap.add_argument("--omp-wait-policy", choices=["inherit", "passive", "active"],
                    default="inherit",
                    help="OMP_WAIT_POLICY for the timed processes; 'passive' keeps idle "
                         "OpenMP threads from spinning, which matters on a busy machine")
    ap.add_argument("--case-timeout", type=float, default=900.0)
    ap.add_argument("--out", type=Path, default=None, help="folder for rasterizer.json / .md")
    ap.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker:
        backend, n, size, reps, warmup = args.worker
        w, h = map(int, size.split("x"))
        print(json.dumps(worker(backend, int(n), w, h, int(reps), int(warmup))))
        return 0

    import torch
    ns = [int(s) for s in args.gaussians.split(",")]
    sizes = [tuple(map(int, s.split("x"))) for s in args.sizes.split(",")]
    backends = args.backends.split(",")
    rows = []
    for n in ns:
        for (w, h) in sizes:
            elems, pairs, per_tile = padded_elements(n, w, h)
            row = {"n": n, "width": w, "height": h, "pairs": pairs,
                   "mean_gaussians_per_tile": per_tile, "ref_padded_elements": elems}
            cpu_group = [be for be in backends if be in CPU_VARIANTS]
            if cpu_group:  # timed together, interleaved
                got = run_case(args, "+".join(cpu_group), n, w, h, args.reps)
                row.update(got if len(cpu_group) > 1 else {cpu_group[0]: got})
            for be in backends:
                if be in CPU_VARIANTS:
                    continue
                if be == "reference":
                    est_gb = elems * REF_BYTES_PER_ELEMENT / 1e9
                    est_s = elems * REF_SECONDS_PER_ELEMENT
                    if est_gb > args.ref_max_gb or est_s > args.ref_max_s:
                        row[be] = {"skipped": f"estimated {est_gb:.1f} GB, {est_s:.0f} s "
                                              f"per iteration"}
                        continue
                reps = args.ref_reps if be == "reference" else args.reps
                row[be] = run_case(args, be, n, w, h, reps)
            rows.append(row)
            print(_format_row(row, backends), flush=True)

    meta = {"torch": torch.__version__, "threads": torch.get_num_threads(),
            "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
            "python": platform.python_version(), "time": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "warmup": args.warmup,
            "omp_wait_policy": (os.environ.get("OMP_WAIT_POLICY", "default")
                                if args.omp_wait_policy == "inherit" else args.omp_wait_policy),
            "load_average": os.getloadavg(), "note": "median of --reps runs; shared machine, noisy"}
    table = _table(rows, backends)
    print()
    print(table)
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "rasterizer.json").write_text(json.dumps({"meta": meta, "rows": rows},
                                                             indent=2))
        (args.out / "rasterizer.md").write_text(table + "\n")
    return 0


def _cell(r: dict | None) -> str:
    if r is None:
        return "–"
    if "skipped" in r:
        return "skipped"
    if "error" in r:
        return "error"
    return f"{r['median_ms']:.1f} ms ({r['fwd_median_ms']:.1f}+{r['bwd_median_ms']:.1f}; " \
           f"CPU {r['cpu_time_median_ms']:.1f}), {r['peak_rss_mb']:.0f} MB"


def _format_row(row: dict, backends: list[str]) -> str:
    parts = [f"N={row['n']:>6} {row['width']}x{row['height']}"]
    parts += [f"{be}: {_cell(row.get(be))}" for be in backends]
    return " | ".join(parts)


def _table(rows: list[dict], backends: list[str]) -> str:
    head = ["N", "size", "pairs", "G/tile"] + [f"{be} fwd+bwd (fwd+bwd; CPU time), peak RSS"
                                                for be in backends] + ["reference / cpu"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for row in rows:
        cells = [str(row["n"]), f"{row['width']}x{row['height']}", str(row["pairs"]),
                 f"{row['mean_gaussians_per_tile']:.0f}"]
        cells += [_cell(row.get(be)) for be in backends]
        c, r = row.get("cpu", {}), row.get("reference", {})
        cells.append(f"{r['median_ms'] / c['median_ms']:.1f}×"
                     if "median_ms" in c and "median_ms" in r else "–")
        lines.append("| " + " | ".join(cells) + " |")
    skipped = [row for row in rows if "skipped" in row.get("reference", {})]
    if skipped:
        lines.append("")
        lines.append("Reference skipped where it would not fit: " + "; ".join(
            f"N={row['n']} {row['width']}x{row['height']}: {row['reference']['skipped']}"
            for row in skipped))
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
