"""Reproduce t2m's analogues of the paper's tables on a synthetic suite; writes docs/benchmarks.md + JSON.

Suite (`t2m synth`, exact ground truth): rigid scene with a moving camera;
breathing with intermittent motion; tool dent with intermittent motion; tool
dent with a long static segment. For every sequence and seed:

1. Table 1 — reconstruction (PSNR, SSIM on tissue) of `t2m run` with pose priors
   none / light / heavy (`t2m perturb`'s model, seeded) / clean;
2. Table 2 — trajectory (ATE, RPE) of t2m without a prior, of the front end
   alone (`StereoOdometry`), and of Open3D's RGB-D odometry on the same
   rectified frames and SGBM depth;
3. Table 3 — ablations `no_pose_opt`, `no_gating`, `no_deformation` and the full
   method under light and heavy noise;
4. Cost — seconds per frame by stage and peak memory (one subprocess per run)
   against sequence length and resolution, with PNG plots.

Every figure is the median over seeds with its [min, max]. ``--quick`` shrinks
the suite (160×128, 24 frames, 12–48 frame cost runs, seed 0) to run in under
ten minutes; the default is the full suite (320×256, 60 frames, 50–300 frame
cost runs, seeds 0 and 1). Both map with fewer iterations than the defaults
(``SPEED``; the tables compare settings, not absolutes).

Every run is a cell of ``t2m batch`` (``t2m.batch``, on Ray), the engine users
run their own datasets with: tables 1–3 are one manifest (the four sequences x
the settings and prior levels above x the seeds; ``t2m perturb`` makes the
light / heavy priors, ``t2m eval`` scores each run), ``--jobs`` cells at a time
(default 2, one thread each on 2 cores: about twice the throughput of one
2-thread process, because much of a mapper iteration is single-threaded Python
and small torch ops); the cost runs are a second manifest, one cell at a time
with every core's threads (peak RSS: the cell's process alone). Both write
their manifest, cells and ``results.{md,csv,json}`` under OUT; a rerun skips the
finished cells (``--fresh`` starts afresh). ``--address`` runs the same on a Ray
cluster. The machine, versions, seeds and the command are written into the
output. Nothing is asserted.

The "Online speed" section (the default `t2m run`, sync against async mapping,
at 320×256 and 640×512, with the defaults) comes from `tools/bench_online.py`:
``--online`` runs it and puts its section into the page (replacing the one there);
a run of the tables keeps the section the page has.

    python tools/reproduce.py            # full suite -> docs/benchmarks.md, bench_out/reproduce/full/reproduce.json
    python tools/reproduce.py --quick    # the same tables, smaller -> bench_out/reproduce/quick/benchmarks.md
    python tools/reproduce.py --online   # only the "Online speed" section of docs/benchmarks.md
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SUITE = {
    "rigid, moving": dict(deform="none", motion="moving"),
    "breathing, intermittent": dict(deform="breathing", motion="intermittent"),
    "tool, intermittent": dict(deform="tool", motion="intermittent"),
    "tool, long static": dict(deform="tool", motion="intermittent"),  # segments of half the sequence
}
PRIORS = ("none", "light", "heavy", "clean")
# Fewer mapper iterations than the defaults (t2m/config.py MappingConfig) keep the suite's 40 runs per seed in
# the hour that 2 cores allow; the tables compare settings on equal terms.
SPEED = {"quick": ["mapping.iterations=10", "mapping.iterations_first=60", "mapping.pose_iterations=5"],
         "full": ["mapping.iterations=10", "mapping.iterations_first=100", "mapping.pose_iterations=5"]}


def overrides_note(quick: bool = False) -> str:
    """What every table but "Online speed" overrides, with the defaults it departs from (read from the config)."""
    from t2m.config import load_config

    cfg = load_config()
    parts = []
    for item in SPEED["quick" if quick else "full"]:
        key, _, value = item.partition("=")
        section, name = key.split(".")
        parts.append(f"`{key}` {value} (default {getattr(getattr(cfg, section), name)})")
    return f"Overrides the defaults: {', '.join(parts)}; everything else default (`configs/synthetic.yaml`)."


ONLINE_HEADING = "## Online speed"
ABLATIONS = {"full": [], "no_pose_opt": ["mapping.no_pose_opt=true"],
             "no_gating": ["mapping.no_gating=true", "odometry.use_gate=false"],
             "no_deformation": ["mapping.no_deformation=true"]}


def _med(values):
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    return (float(np.median(v)), float(v.min()), float(v.max())) if v.size else (float("nan"),) * 3


def _cell(values, fmt=".2f"):
    m, lo, hi = _med(values)
    if not np.isfinite(m):
        return "–"
    return f"{m:{fmt}}" if lo == hi else f"{m:{fmt}} [{lo:{fmt}}–{hi:{fmt}}]"


def _sequence(out: Path, name: str, seed: int, frames: int, size: tuple[int, int]) -> Path:
    from t2m.config import SynthConfig
    from t2m.synthetic import write_sequence

    seq = out / "sequences" / f"{_slug(name)}_s{seed}_n{frames}_{size[0]}x{size[1]}"
    if not (seq / "groundtruth.txt").is_file():
        extra = dict(SUITE[name])
        if name == "tool, long static":  # one still half, then one moving half
            extra["segment_frames"] = max(frames // 2, 2)
        cfg = SynthConfig(frames=frames, width=size[0], height=size[1], seed=seed, pngs=True, **extra)
        write_sequence(cfg, seq, overwrite=True, progress=False)
    return seq


def _frontend_and_open3d(ws: Path) -> dict:
    """The front end alone and Open3D RGB-D odometry, on the depth maps `t2m run` wrote into ``ws``."""
    from t2m.config import DEFAULT_CONFIG, load_config
    from t2m.eval.baselines import open3d_rgbd_odometry
    from t2m.eval.trajectory_metrics import trajectory_errors
    from t2m.chain import FrontEnd
    from t2m.io.depth import read_workspace_depth

    cfg = load_config(DEFAULT_CONFIG.parent / "synthetic.yaml")
    # the rectification the run recorded: the very frames it saw, with the depth maps it saved
    with FrontEnd.from_workspace(ws, cfg) as fe:
        rect, gt = fe.rectifier, fe.raw.poses  # raw left camera, as the trajectories below
        steps = [fe.step(t, depth=read_workspace_depth(ws, t)) for t in range(len(fe))]
        front = trajectory_errors(fe.trajectory("raw").T_w_c, gt).as_dict()
    frames, depths = [s.frame for s in steps], [s.depth for s in steps]
    T_o3d, _ = open3d_rgbd_odometry([f.left for f in frames], depths, rect.K, rect.T_rect_raw)
    return {"frontend": front, "open3d": trajectory_errors(T_o3d, gt).as_dict()}


def _slug(name: str) -> str:
    return name.replace(", ", "_").replace(" ", "-")


def _batch(manifest: dict, out: Path, args: argparse.Namespace, cpus_per_cell: int, label: str) -> tuple:
    """Write ``manifest`` to OUT/<label>.yaml and run it with `t2m batch`'s engine into OUT/<label>/."""
    from t2m.batch import BatchOptions, load_manifest, plan_cells, run_batch

    t0 = time.time()
    path = out / f"{label}.yaml"
    path.write_text(json.dumps(manifest, indent=1))  # JSON is YAML
    m = load_manifest(path)
    if args.fresh:
        shutil.rmtree(out / label, ignore_errors=True)

    def progress(st) -> None:
        if st.last:
            print(f"[{label} {st.done + st.skipped + st.failed}/{st.total}] {st.last} "
                  f"({time.time() - t0:.0f} s)", file=sys.stderr)
            st.last = ""

    res = run_batch(m, out / label, BatchOptions(address=args.address, cpus_per_cell=cpus_per_cell), progress)
    if res.failed:
        raise SystemExit(f"reproduce: {len(res.failed)} {label} run(s) failed: "
                         + "; ".join(f"{k}: {v}" for k, v in res.failed.items()))
    return m, plan_cells(m), res


def _cost_batch(out: Path, lengths: tuple, sizes: tuple, frames: int, size: tuple[int, int], speed: list[str],
                args: argparse.Namespace) -> tuple[list[dict], list[dict]]:
    """The cost runs, one cell at a time with every core: s/frame by stage, Gaussians, peak RSS of the cell."""
    from t2m.config import DEFAULT_CONFIG
    from t2m.io.metrics import read_metrics

    runs = [(n, size) for n in lengths] + [(frames, sz) for sz in sizes]
    seqs = {}
    for n, sz in runs:
        seqs[f"n{n}_{sz[0]}x{sz[1]}"] = str(_sequence(out, "tool, intermittent", 0, n, sz))
    manifest = {"config": str(DEFAULT_CONFIG.parent / "synthetic.yaml"), "set": speed,
                "sequences": [{"name": k, "path": v} for k, v in seqs.items()], "settings": {"cost": []}}
    _, cells, _ = _batch(manifest, out, args, os.cpu_count() or 1, "batch_cost")
    by_name = {c.sequence: c for c in cells}
    rows = []
    for n, sz in runs:
        m = read_metrics(by_name[f"n{n}_{sz[0]}x{sz[1]}"].workspace(out / "batch_cost"))
        rows.append({"frames": n, "size": f"{sz[0]}x{sz[1]}", "seconds_median": m["summary"]["seconds_median"],
                     "peak_rss_mb": m["batch"]["peak_rss_mb"], "n_gaussians": m["summary"].get("n_gaussians")})
    return rows[:len(lengths)], rows[len(lengths):]


def _plot(path: Path, rows: list[dict], key: str, xlabel: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs = [r[key] for r in rows]
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.5))
    for stage in ("total", "mapping", "depth", "frontend"):
        ax[0].plot(range(len(xs)), [r["seconds_median"].get(stage, np.nan) for r in rows], "o-", label=stage)
    ax[0].set_xticks(range(len(xs)), [str(x) for x in xs])
    ax[0].set_xlabel(xlabel)
    ax[0].set_ylabel("median s / frame")
    ax[0].legend(fontsize=8)
    ax[1].plot(range(len(xs)), [r["peak_rss_mb"] for r in rows], "o-", color="k")
    ax[1].set_xticks(range(len(xs)), [str(x) for x in xs])
    ax[1].set_xlabel(xlabel)
    ax[1].set_ylabel("peak RSS (MB)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _parse_args(argv) -> argparse.Namespace:
    """The command line (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="160x128, 24 frames, one seed, fewer iterations")
    p.add_argument("--online", action="store_true",
                   help="only the Online speed section into the page: tools/bench_online.py, given the arguments "
                        "this parser does not know (e.g. --frames 300 --psnr)")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="scene / noise seeds (default: 0)")
    p.add_argument("--jobs", type=int, default=2, help="runs of tables 1-3 at a time (Ray cells; default 2)")
    p.add_argument("--address", default=None, help="run the cells on this Ray cluster (auto, ray://HOST:10001)")
    p.add_argument("--fresh", action="store_true", help="redo every run (default: keep the finished cells)")
    p.add_argument("--frames", type=int, default=None, help="frames of the table sequences (smoke runs)")
    p.add_argument("--size", default=None, metavar="WxH", help="size of the table sequences (smoke runs)")
    p.add_argument("--out", default="bench_out/reproduce")
    p.add_argument("--doc", default=None, help="page to write (default: docs/benchmarks.md for the full suite, "
                   "OUT/quick/benchmarks.md for --quick, so a quick run never replaces the committed page)")
    args, rest = p.parse_known_args(argv)
    if rest and not args.online:
        p.error(f"unrecognized arguments: {' '.join(rest)}")
    args.online_args = rest
    return args


def _tables_manifest(out: Path, seeds: list[int], frames: int, size: tuple[int, int], speed: list[str]) -> dict:
    """Write the sequences; returns the manifest of tables 1-3 (every sequence x setting x prior level x seed)."""
    from t2m.config import DEFAULT_CONFIG

    seqs = []
    for name in SUITE:
        for seed in seeds:
            seq = _sequence(out, name, seed, frames, size)
        template = str(seq.parent / f"{_slug(name)}_s{{seed}}_n{frames}_{size[0]}x{size[1]}")  # as _sequence
        seqs.append({"name": _slug(name), "path": template, "gt": template,
                     "prior": template + "/groundtruth.txt"})  # clean; light / heavy: `t2m perturb` of it
    settings = {"full": {"set": [], "priors": list(PRIORS)}}
    settings.update({a: {"set": ABLATIONS[a], "priors": ["light", "heavy"]} for a in ABLATIONS if a != "full"})
    return {"config": str(DEFAULT_CONFIG.parent / "synthetic.yaml"), "set": speed, "seeds": seeds,
            "sequences": seqs, "settings": settings}


def _table_results(cells: list, out: Path) -> dict:
    """{(name, seed, setting, prior): {summary, trajectory, images}} of the finished cells (their metrics.json),
    and table 2's baselines (front end alone, Open3D) on the workspaces without a prior."""
    from t2m.io.metrics import read_metrics

    names = {_slug(n): n for n in SUITE}
    done = {}
    for c in cells:
        ws = c.workspace(out)
        m = read_metrics(ws)
        abl = c.setting.rsplit("-", 1)[0] if c.prior_level != "none" else c.setting
        r = {"summary": m["summary"], "trajectory": m["eval"]["trajectory"], "images": m["eval"].get("images", {})}
        if (abl, c.prior_level) == ("full", "none"):
            r["baselines"] = _frontend_and_open3d(ws)
        done[(names[c.sequence], c.seed, abl, c.prior_level)] = r
    return done


def _collect_tables(done: dict, seeds: list[int]) -> dict:
    """Group the finished runs into the cells of tables 1 (``t1``), 2 (``t2``) and 3 (``t3``), seeds as lists."""
    results: dict = {"t1": {}, "t2": {}, "t3": {}}
    for name in SUITE:
        for seed in seeds:
            runs = {(a, pr): r for (n_, s_, a, pr), r in done.items() if (n_, s_) == (name, seed)}
            for prior in PRIORS:
                results["t1"].setdefault((name, prior), []).append(runs[("full", prior)]["images"])
            full = runs[("full", "none")]
            results["t2"].setdefault(name, []).append({"t2m": full["trajectory"], **full["baselines"]})
            for (abl, prior), r in runs.items():
                if prior in ("light", "heavy"):
                    results["t3"].setdefault((name, abl, prior), []).append(
                        {"psnr": r["images"].get("psnr_mean_db"), "ate": r["trajectory"]["ate_rmse_mm"]})
    return results


def _run_meta(args: argparse.Namespace, quick: bool, seeds: list[int], frames: int, size: tuple[int, int],
              speed: list[str], threads: int, t_start: float) -> dict:
    """The command, machine, versions and settings written into the page and the JSON."""
    import cv2
    import open3d as o3d
    import torch

    return {"command": "python tools/reproduce.py" + (" --quick" if quick else ""), "seeds": seeds,
            "frames": frames, "size": f"{size[0]}x{size[1]}", "mapping overrides": speed,
            "machine": f"{platform.platform()}, {platform.processor() or platform.machine()}, "
                       f"{os.cpu_count()} cores; `t2m batch` on Ray ({args.address or 'local'}): tables 1-3 "
                       f"{args.jobs} cell(s) at a time x {threads} torch thread(s), cost: one cell at a time, "
                       f"{os.cpu_count()} torch threads",
            "versions": {"python": platform.python_version(), "torch": torch.__version__, "open3d": o3d.__version__,
                         "opencv": cv2.__version__, "numpy": np.__version__},
            "minutes": round((time.time() - t_start) / 60, 1)}


def _doc_header(meta: dict, quick: bool, seeds: list[int], frames: int, speed: list[str]) -> list[str]:
    """The page's title and its provenance paragraph."""
    return [f"# Benchmarks ({'quick' if quick else 'full'} suite)", "",
            f"Generated by `{meta['command']}` — do not edit by hand. Machine: {meta['machine']}; "
            f"versions: {', '.join(f'{k} {v}' for k, v in meta['versions'].items())}; seeds {seeds}; "
            f"{frames} frames at {meta['size']}; mapping overrides {speed}; config `configs/synthetic.yaml`; "
            f"took {meta['minutes']} min. Cells: median over seeds [min–max].", ""]


def _doc_tables(results: dict, quick: bool) -> list[str]:
    """Markdown of the table 1, 2 and 3 analogues."""
    note = overrides_note(quick)
    doc = ["## Table 1 analogue — reconstruction under pose priors (PSNR dB / SSIM on tissue)", "",
           note, "",
           "| sequence | " + " | ".join(PRIORS) + " |", "|---|" + "---|" * len(PRIORS)]
    for name in SUITE:
        cells = [f"{_cell([i.get('psnr_mean_db') for i in results['t1'][(name, pr)]])} / "
                 f"{_cell([i.get('ssim_mean') for i in results['t1'][(name, pr)]], '.3f')}" for pr in PRIORS]
        doc.append(f"| {name} | " + " | ".join(cells) + " |")
    doc += ["", "## Table 2 analogue — trajectory without a prior (ATE mm aligned / RPE mm / RPE deg)", "",
            note, "",
            "| sequence | t2m | t2m front end alone | Open3D RGB-D odometry |", "|---|---|---|---|"]
    for name in SUITE:
        rs = results["t2"][name]
        cells = []
        for k in ("t2m", "frontend", "open3d"):
            cells.append(f"{_cell([r[k]['ate_rmse_mm'] for r in rs], '.3f')} / "
                         f"{_cell([r[k]['rpe_trans_rmse_mm'] for r in rs], '.3f')} / "
                         f"{_cell([r[k]['rpe_rot_rmse_deg'] for r in rs], '.3f')}")
        doc.append(f"| {name} | " + " | ".join(cells) + " |")
    doc += ["", "## Table 3 analogue — ablations under light and heavy noise (PSNR dB / ATE mm)", "",
            note, "",
            "| sequence | noise | " + " | ".join(ABLATIONS) + " |", "|---|---|" + "---|" * len(ABLATIONS)]
    for name in SUITE:
        for prior in ("light", "heavy"):
            cells = [f"{_cell([r['psnr'] for r in results['t3'][(name, a, prior)]])} / "
                     f"{_cell([r['ate'] for r in results['t3'][(name, a, prior)]], '.3f')}" for a in ABLATIONS]
            doc.append(f"| {name} | {prior} | " + " | ".join(cells) + " |")
    return doc


def _doc_cost(cost_len: list[dict], cost_res: list[dict], tag: str, quick: bool) -> list[str]:
    """Markdown of the cost table, its note and the two plots."""
    doc = ["", "## Cost — seconds per frame by stage (median) and peak RSS", "",
           overrides_note(quick) + " The default `t2m run`'s cost is in \"Online speed\" below.", "",
           "| frames | size | total | mapping | depth | front end | Gaussians | peak RSS MB |",
           "|---|---|---|---|---|---|---|---|"]
    for r in cost_len + cost_res:
        s = r["seconds_median"]
        doc.append(f"| {r['frames']} | {r['size']} | {s.get('total', 0):.3f} | {s.get('mapping', 0):.3f} | "
                   f"{s.get('depth', 0):.3f} | {s.get('frontend', 0):.3f} | {r['n_gaussians']} | "
                   f"{r['peak_rss_mb']:.0f} |")
    doc += ["", "Peak RSS is that of the whole `t2m run` process (imports of torch, Open3D, GTSAM and OpenCV "
            "included), read from `getrusage` in a subprocess per run.", "",
            f"![cost against sequence length](benchmarks/cost_length_{tag}.png)",
            f"![cost against resolution](benchmarks/cost_resolution_{tag}.png)", ""]
    return doc


def _online_section(page: Path) -> list[str]:
    """The page's "Online speed" section (to its end), or nothing."""
    if not page.is_file():
        return []
    lines = page.read_text().splitlines()
    at = next((i for i, x in enumerate(lines) if x.startswith(ONLINE_HEADING)), None)
    return [] if at is None else lines[at:] + [""]


def _run_online(args: argparse.Namespace) -> int:
    """``--online``: tools/bench_online.py, its section put into the page in place of the old one."""
    import bench_online

    page = Path(args.doc or ROOT / "docs" / "benchmarks.md")
    extra = list(args.online_args) + ["--out", str(Path(args.out))]
    if bench_online.main(extra) != 0:
        return 1
    section = (Path(args.out) / "online" / "online.md").read_text().splitlines()
    lines = page.read_text().splitlines() if page.is_file() else ["# Benchmarks", ""]
    at = next((i for i, x in enumerate(lines) if x.startswith(ONLINE_HEADING)), len(lines))
    page.write_text("\n".join(lines[:at] + section) + "\n")
    print(f"wrote the Online speed section of {page}")
    return 0


def main(argv=None) -> int:
    from t2m.batch.engine import import_ray

    args = _parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if args.online:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        return _run_online(args)
    t_start = time.time()
    quick = args.quick
    seeds = args.seeds or ([0] if quick else [0, 1])
    size, frames = ((160, 128), 24) if quick else ((320, 256), 60)
    if args.frames is not None:
        frames = args.frames
    if args.size is not None:
        size = tuple(int(v) for v in args.size.lower().split("x"))
    speed = SPEED["quick" if quick else "full"]
    threads = max(1, (os.cpu_count() or 1) // args.jobs)
    lengths = (12, 24, 48) if quick else (50, 100, 300)
    sizes = ((160, 128), (320, 256)) if quick else ((160, 128), (320, 256), (640, 512))
    out = Path(args.out).absolute() / ("quick" if quick else "full")
    out.mkdir(parents=True, exist_ok=True)
    args.doc = args.doc or str(out / "benchmarks.md" if quick else ROOT / "docs" / "benchmarks.md")

    # Sequences first (cheap), then every run of tables 1-3 as a cell of one batch, then the cost batch.
    manifest = _tables_manifest(out, seeds, frames, size, speed)
    print(f"tables 1-3: `t2m batch` of {out / 'batch_tables.yaml'}, {args.jobs} cell(s) at a time, "
          f"{threads} torch thread(s) each", file=sys.stderr)
    ray = import_ray()
    ray.init(address=args.address, **({} if args.address else {"num_cpus": threads * args.jobs}),
             include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    try:
        _, cells, _ = _batch(manifest, out, args, threads, "batch_tables")
        cost_len, cost_res = _cost_batch(out, lengths, sizes, frames, size, speed, args)
    finally:
        ray.shutdown()
    results = _collect_tables(_table_results(cells, out / "batch_tables"), seeds)
    plots = Path(args.doc).parent / "benchmarks"  # beside the generated page
    plots.mkdir(parents=True, exist_ok=True)
    tag = "quick" if quick else "full"
    _plot(plots / f"cost_length_{tag}.png", cost_len, "frames", "frames")
    _plot(plots / f"cost_resolution_{tag}.png", cost_res, "size", "resolution")

    meta = _run_meta(args, quick, seeds, frames, size, speed, threads, t_start)
    doc = (_doc_header(meta, quick, seeds, frames, speed) + _doc_tables(results, quick)
           + _doc_cost(cost_len, cost_res, tag, quick))
    doc += _online_section(Path(args.doc))  # kept: `--online` regenerates it
    Path(args.doc).write_text("\n".join(doc))
    flat = {"meta": meta, "t1": {" | ".join(k): v for k, v in results["t1"].items()},
            "t2": results["t2"], "t3": {" | ".join(k): v for k, v in results["t3"].items()},
            "cost_length": cost_len, "cost_resolution": cost_res}
    (out / "reproduce.json").write_text(json.dumps(flat, indent=1, default=float))
    print("\n".join(doc))
    print(f"\nwrote {args.doc} and {out / 'reproduce.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
