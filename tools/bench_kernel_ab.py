#!/usr/bin/env python
"""A/B of compositing-kernel variants in one process, their calls interleaved (issue 11).

    python tools/bench_kernel_ab.py --variant NAME=PATH [--variant NAME=PATH ...]
                                    [--gaussians 10000] [--size 320x256] [--scene FILE.pt]
                                    [--reps 40] [--out DIR]

Each PATH is a copy of ``t2m/mapping/rasterizer/csrc/rasterize.cpp`` (a variant you are
trying; ``tree`` = the one in this checkout). Each is built as its own shared library with
the project's flags (``cpu._CFLAGS``), and the forward and backward compositing of every
variant are called on the same scene, one after the other, repetition by repetition — so
that the drift of a shared machine's speed (30 % between neighbouring runs on the project's
VM) hits all variants alike. Separate processes, one per tree, cannot resolve a 5 % change
there.

The scene: the rasterizer bench's (``tools/bench_rasterizer.py``: N Gaussians uniform in the
frustum) projected and binned by this checkout, or ``--scene FILE.pt``: a dict of tensors
``m2`` (N, 2), ``co`` (N, 3), ``op`` (N,), ``feats`` (N, 4), ``offsets``, ``ids`` and ints
``W``, ``H``, optionally ``mask`` (H, W) bool, the pixel mask (e.g. saved from the arguments of
``cpu.composite_cpu`` during a ``t2m run``).
The variants must keep the C ABI of this checkout (``t2m_raster_forward_f32`` /
``t2m_raster_backward_f32``, ABI 6). Prints medians and minima of the forward and the
backward per variant and each output's largest relative difference from the first variant
(the images and the summed Gaussian gradients); ``--out`` writes ``kernel_ab.json``. No
timing is asserted anywhere.
"""

from __future__ import annotations

import _here  # noqa: E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: idle OpenMP threads must not spin

import argparse  # noqa: E402
import ctypes  # noqa: E402
import hashlib  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

ROOT = _here.ROOT  # this checkout (first on sys.path); tools/ is sys.path[0] as for every script here


def _scene(args) -> dict:
    import torch

    from t2m.mapping import rasterizer as rz
    if args.scene:
        d = torch.load(args.scene)
        return {k: (v.contiguous() if hasattr(v, "contiguous") else v) for k, v in d.items()}
    from bench_rasterizer import make_scene
    W, H = (int(x) for x in args.size.lower().split("x"))
    params, K, T = make_scene(args.gaussians, W, H)
    with torch.no_grad():
        proj = rz._project(*params[:4], K, T, W, H, rz.DEFAULT_NEAR, True)
        bins = rz._bin(proj, W, H, True)
    feats = torch.cat([params[4], proj.depth[:, None]], 1)
    return {"m2": proj.means2d, "co": proj.conics, "op": proj.opacity, "feats": feats.detach(),
            "offsets": bins.offsets, "ids": bins.gauss_ids, "W": W, "H": H}


def _build(name: str, path: Path, build_root: Path) -> ctypes.CDLL:
    from torch.utils.cpp_extension import load

    from t2m.mapping.rasterizer import cpu
    src = path.read_bytes()
    tag = hashlib.sha1(src + " ".join(cpu._CFLAGS).encode()).hexdigest()[:10]
    d = build_root / f"{name}_{tag}"
    d.mkdir(parents=True, exist_ok=True)
    (d / "rasterize.cpp").write_bytes(src)
    lib = ctypes.CDLL(load(name=f"t2m_kernel_ab_{name}_{tag}", sources=[str(d / "rasterize.cpp")],
                           extra_cflags=list(cpu._CFLAGS), extra_ldflags=list(cpu._LDFLAGS),
                           build_directory=str(d), is_python_module=False, verbose=False))
    if lib.t2m_raster_abi_version() != cpu._ABI_VERSION:
        raise SystemExit(f"bench_kernel_ab: {path}: ABI {lib.t2m_raster_abi_version()}, this checkout has "
                         f"{cpu._ABI_VERSION}")
    return lib


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variant", action="append", default=[], metavar="NAME=PATH",
                    help="a rasterize.cpp variant; PATH 'tree' = this checkout's (repeatable; default: tree)")
    ap.add_argument("--gaussians", type=int, default=10000)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--scene", default=None, help="a saved scene (.pt) instead of the bench's")
    ap.add_argument("--reps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)


    from t2m.mapping.rasterizer import cpu
    if cpu.load_extension() is None:
        raise SystemExit(f"bench_kernel_ab: the rasterizer extension is unavailable ({cpu.extension_error()})")
    variants = {}
    for spec in args.variant or ["tree=tree"]:
        name, _, path = spec.partition("=")
        if not name or not path:
            raise SystemExit(f"bench_kernel_ab: --variant must be NAME=PATH, got {spec!r}")
        p = ROOT / "t2m/mapping/rasterizer/csrc/rasterize.cpp" if path == "tree" else Path(path)
        if not p.is_file():
            raise SystemExit(f"bench_kernel_ab: {p}: no such file")
        variants[name] = p
    build_root = Path(tempfile.gettempdir()) / "t2m-kernel-ab"
    libs = {name: _build(name, p, build_root) for name, p in variants.items()}
    return _compare(libs, variants, _scene(args), args)


def _compare(libs: dict, variants: dict, sc: dict, args) -> int:
    """Time the variants interleaved on ``sc``; print the table, write the JSON."""
    import torch

    from t2m.mapping.rasterizer import cpu
    W, H, n = int(sc["W"]), int(sc["H"]), int(sc["m2"].shape[0])
    P, nt = cpu._p, torch.get_num_threads()
    g = torch.Generator().manual_seed(5)
    g_rgb, g_depth, g_alpha = torch.rand(H, W, 3, generator=g), torch.rand(H, W, generator=g), torch.rand(
        H, W, generator=g)
    consts = [ctypes.c_int64(n), W, H, ctypes.c_double(cpu.ALPHA_MIN), ctypes.c_double(cpu.ALPHA_MAX),
              ctypes.c_double(cpu.T_MIN), ctypes.c_double(cpu.DEPTH_ALPHA_MIN), None, nt]
    # the forward takes the pixel mask (a saved scene's "mask", (H, W) bool, else none) after the background
    mask = sc.get("mask")
    mask = None if mask is None else mask.contiguous().view(torch.uint8)
    consts_fwd = consts[:-1] + [P(mask), nt]
    colors, depths = sc["feats"][:, :3].contiguous(), sc["feats"][:, 3].contiguous()
    scene = [P(sc[k]) for k in ("m2", "co", "op")] + [P(colors), P(depths)] + [P(sc[k]) for k in ("offsets", "ids")]

    def once(lib):
        rgb = torch.empty(H, W, 3)
        depth, alpha, dsum, t_final = (torch.empty(H, W) for _ in range(4))
        last = torch.empty(H, W, dtype=torch.int32)
        scratch = torch.empty(nt, n, lib.t2m_raster_grad_slots())
        grads = [torch.empty(n, 2), torch.empty(n, 3), torch.empty(n), torch.empty(n, 3), torch.empty(n)]
        t0 = time.perf_counter()
        rc = lib.t2m_raster_forward_f32(*scene, *consts_fwd, P(rgb), P(depth), P(alpha), P(dsum), P(t_final), P(last))
        t1 = time.perf_counter()
        rc |= lib.t2m_raster_backward_f32(*scene, *consts, P(g_rgb), P(g_depth), P(g_alpha), None, P(t_final),
                                          P(dsum), P(last), P(scratch), *(P(x) for x in grads), None)
        t2 = time.perf_counter()
        if rc:
            raise SystemExit("bench_kernel_ab: a kernel failed")
        return (t1 - t0, t2 - t1), (rgb, depth, alpha, *grads)

    times = {k: [] for k in libs}
    outs = {}
    for i in range(args.warmup + args.reps):
        for k, lib in libs.items():
            t, o = once(lib)
            if i >= args.warmup:
                times[k].append(t)
            outs[k] = o
    first = next(iter(libs))
    rows = []
    print(f"bench_kernel_ab: {n} Gaussians, {W}x{H}, {int(sc['ids'].shape[0])} pairs, {nt} threads, "
          f"{args.reps} interleaved repetitions (ms)")
    print(f"{'variant':>12} {'fwd med':>8} {'fwd min':>8} {'bwd med':>8} {'bwd min':>8} {'sum med':>8}  "
          f"max rel diff vs {first}")
    for k in libs:
        f = [1e3 * a for a, _ in times[k]]
        b = [1e3 * b for _, b in times[k]]
        diff = max(float((x - y).abs().max() / y.abs().max().clamp_min(1e-30)) for x, y in zip(outs[k], outs[first]))
        row = {"variant": k, "source": str(variants[k]), "fwd_median_ms": statistics.median(f), "fwd_min_ms": min(f),
               "bwd_median_ms": statistics.median(b), "bwd_min_ms": min(b), "max_rel_diff": diff}
        rows.append(row)
        print(f"{k:>12} {row['fwd_median_ms']:8.2f} {row['fwd_min_ms']:8.2f} {row['bwd_median_ms']:8.2f} "
              f"{row['bwd_min_ms']:8.2f} {row['fwd_median_ms'] + row['bwd_median_ms']:8.2f}  {diff:.1e}")
    if args.out:
        args.out.mkdir(parents=True, exist_ok=True)
        doc = {"gaussians": n, "width": W, "height": H, "pairs": int(sc["ids"].shape[0]), "threads": nt,
               "reps": args.reps, "scene": args.scene or "bench_rasterizer.make_scene", "load": os.getloadavg()[0],
               "rows": rows}
        (args.out / "kernel_ab.json").write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
