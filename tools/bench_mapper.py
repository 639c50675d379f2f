"""Acceptance figures of the online mapper (issue 5) on synthetic scenes; writes JSON + markdown.

    python tools/bench_mapper.py --out DIR [--frames 40] [--long-frames 200] [--only rigid,tool,init,pose,long]
    python tools/bench_mapper.py --out DIR --only maptrack [--set freeze_visits=-66]

Cases (320×256 unless --size):

- ``rigid``: deform none, moving camera, ground-truth poses, gate closed: mean PSNR.
- ``tool``: tool deformation (intermittent camera), GT poses: mean PSNR with the
  deformation vs ``no_deformation``.
- ``init``: the same tool sequence with track-anchored vs zero deformation
  initialisation, PSNR curves per iteration (mean over frames) and the
  iterations each needs to reach a PSNR target.
- ``pose``: rigid scene, every 2nd frame's pose perturbed by 1 mm and 0.5°
  (random directions), gate open, GT tracks: pose error before/after.
- ``long``: tool + intermittent over ``--long-frames`` frames with the gate
  from the camera motion: ms/frame per block of 20 frames, Gaussian count,
  mean PSNR, the largest error of the refined pose against the GT prior it
  started from (the pose increment's drift), peak RSS.
- ``maptrack`` (not in the default set): 3D tracking through the map (the
  predecessor's readout: GT track points bound to their 3 nearest Gaussians
  after frame 0, later positions the median of their deformed centres; and the
  anchors' deformation field at the point), breathing and tool deformation,
  intermittent camera, GT poses: the error of the displacement since frame 0
  against the GT motion (:func:`map_tracks`; docs/mapper.md, "Tracking through
  the map").
- ``profile`` (not in the default set): the cost of one mapping iteration by
  stage (deformation, projection, binning, compositing forward and backward,
  losses, Adam, bookkeeping) at ``--profile-sizes`` × ``--profile-gaussians``,
  with the projection and the deformation in torch ops (before issue 11) and/or
  the fused C++ kernels (``--profile-variants torch,fused``), the
  uncut ``Mapper._iterate`` beside it, and the per-frame growth, pruning and
  final render. ``python tools/bench_mapper.py --out DIR --only profile``.

Tracks are the scene's exact GT tracks (the mapper's input contract, without
the LK tracker's noise). Timings are wall clock on whatever machine runs it:
report the load with them; never assert them.
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: idle OpenMP threads must not spin

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import resource  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from t2m.config import MappingConfig, SynthConfig  # noqa: E402
from t2m.geometry.se3 import pose_distance, se3_exp  # noqa: E402
from t2m.mapping.mapper import Mapper  # noqa: E402
from t2m.synthetic import SyntheticScene  # noqa: E402


def _corr(fa, fb):
    vis = fa.tracks["visible"] & fb.tracks["visible"]
    return fa.tracks["points"][vis], fb.tracks["points"][vis], np.ones(int(vis.sum()), np.float32)


def run_sequence(sc, cfg, frames, *, gate=None, perturb=None, record_curve=False, frames_cache=None):
    m = Mapper(sc.K, sc.width, sc.height, cfg, record_curve=record_curve)
    out, prev = [], None
    for t in range(frames):
        f = frames_cache[t] if frames_cache is not None else sc.render(t, tracks=True)
        T_init = f.T_w_c if perturb is None or t not in perturb else f.T_w_c @ perturb[t]
        g = bool(gate[t]) if gate is not None else False
        r = m.process(t, f.left, f.depth_left, f.mask_left, T_init, g, None if prev is None else _corr(prev, f))
        err0 = pose_distance(T_init, f.T_w_c)
        err1 = pose_distance(r.T_w_c, f.T_w_c)
        out.append({"t": t, "psnr": r.psnr, "n": r.n_gaussians, "anchors": r.n_anchors, "added": r.n_added,
                    "seconds": r.seconds, "iterations": r.iterations, "status": r.status,
                    "err_t0_mm": 1e3 * float(err0[0]), "err_r0_deg": float(np.rad2deg(err0[1])),
                    "err_t1_mm": 1e3 * float(err1[0]), "err_r1_deg": float(np.rad2deg(err1[1])),
                    "curve": r.psnr_curve})
        prev = f
    return out


def _perturbations(frames, seed=0, trans=1e-3, rot_deg=0.5, every=2):
    rng = np.random.default_rng(seed)
    out = {}
    for t in range(1, frames, every):
        a, b = rng.normal(size=3), rng.normal(size=3)
        out[t] = se3_exp(np.concatenate([trans * a / np.linalg.norm(a), np.deg2rad(rot_deg) * b / np.linalg.norm(b)]))
    return out


def _parse_args() -> argparse.Namespace:
    """The command line (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True)
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--long-frames", type=int, default=200)
    ap.add_argument("--size", default="320x256")
    ap.add_argument("--only", default="rigid,tool,init,pose,long")
    ap.add_argument("--iterations", type=int, default=None, help="override mapping.iterations")
    ap.add_argument("--profile-sizes", default="320x256,640x512", help="profile: comma-separated WxH")
    ap.add_argument("--profile-gaussians", default="10000,20000", help="profile: comma-separated N")
    ap.add_argument("--profile-reps", type=int, default=15, help="profile: timed iterations per case")
    ap.add_argument("--profile-variants", default="torch,fused",
                    help="profile: torch (projection and deformation in torch ops, before issue 11) "
                         "and/or fused (the C++ kernels)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                    help="override a mapping.* value (repeatable), e.g. --set anchor_subsample=32")
    return ap.parse_args()


def _base_config(args: argparse.Namespace) -> MappingConfig:
    """The default MappingConfig with ``--iterations`` and every ``--set KEY=VALUE`` applied, validated."""
    base = MappingConfig()
    if args.iterations is not None:
        base.iterations = args.iterations
    for item in args.overrides:
        key, val = item.split("=", 1)
        cur = getattr(base, key)
        setattr(base, key, (val.lower() in ("1", "true")) if isinstance(cur, bool) else type(cur)(val))
    base.validate()
    return base


def _derived_config(base: MappingConfig, **kw) -> MappingConfig:
    """A copy of ``base`` with the fields ``kw`` replaced."""
    c = MappingConfig(**{**base.__dict__, **kw})
    return c


def _mean_psnr(rows) -> float:
    """Mean of the ``psnr`` column of ``rows``."""
    return float(np.mean([r["psnr"] for r in rows]))


def _bench_rigid(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``rigid``: deform none, moving camera, GT poses; fills ``res["rigid"]`` and a markdown line."""
    sc = SyntheticScene(SynthConfig(frames=args.frames, width=W, height=H, deform="none", motion="moving"))
    rows = run_sequence(sc, _derived_config(base), args.frames)
    res["rigid"] = {"mean_psnr": _mean_psnr(rows), "min_psnr": float(min(r["psnr"] for r in rows)), "rows": rows}
    md.append(f"- rigid, GT poses, {args.frames} frames: mean PSNR {res['rigid']['mean_psnr']:.2f} dB "
              f"(min {res['rigid']['min_psnr']:.2f})")


def _bench_tool(args, sc, cache, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``tool``: PSNR with the deformation vs ``no_deformation`` on the cached tool sequence."""
    rows_d = run_sequence(sc, _derived_config(base), args.frames, frames_cache=cache)
    rows_n = run_sequence(sc, _derived_config(base, no_deformation=True), args.frames, frames_cache=cache)
    res["tool"] = {"deformation": _mean_psnr(rows_d), "no_deformation": _mean_psnr(rows_n),
                   "rows_deformation": rows_d, "rows_no_deformation": rows_n}
    md.append(f"- tool, GT poses, {args.frames} frames: mean PSNR deformation {_mean_psnr(rows_d):.2f} dB vs "
              f"no_deformation {_mean_psnr(rows_n):.2f} dB "
              f"(+{_mean_psnr(rows_d) - _mean_psnr(rows_n):.2f} dB)")


def _bench_init(args, sc, cache, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``init``: track-anchored vs zero deformation init, PSNR curves and iterations to a target."""
    rows_t = run_sequence(sc, _derived_config(base), args.frames, record_curve=True, frames_cache=cache)
    rows_z = run_sequence(sc, _derived_config(base, deform_init="zero"), args.frames, record_curve=True,
                          frames_cache=cache)
    ct = np.array([r["curve"] for r in rows_t[1:]])
    cz = np.array([r["curve"] for r in rows_z[1:]])
    mt, mz = ct.mean(0), cz.mean(0)
    # per frame: iterations to reach the zero init's final PSNR − 0.1 dB (the frame's target)
    need_t, need_z = [], []
    for a, b in zip(ct, cz):
        target = min(a[-1], b[-1]) - 0.1
        need_t.append(int(np.argmax(a >= target)))
        need_z.append(int(np.argmax(b >= target)))
    res["init"] = {"mean_curve_tracks": mt.tolist(), "mean_curve_zero": mz.tolist(),
                   "iters_to_target_tracks": float(np.mean(need_t)),
                   "iters_to_target_zero": float(np.mean(need_z)),
                   "mean_psnr_tracks": _mean_psnr(rows_t), "mean_psnr_zero": _mean_psnr(rows_z)}
    steps = list(range(0, len(mt), 5)) + ([len(mt) - 1] if (len(mt) - 1) % 5 else [])
    md.append("- track-anchored vs zero init (tool, GT poses), mean PSNR over frames 1.. after k iterations:")
    md.append("  | k | " + " | ".join(str(k) for k in steps) + " |")
    md.append("  |---|" + "---|" * len(steps))
    md.append("  | tracks | " + " | ".join(f"{mt[k]:.2f}" for k in steps) + " |")
    md.append("  | zero | " + " | ".join(f"{mz[k]:.2f}" for k in steps) + " |")
    md.append(f"  iterations to reach min(final) − 0.1 dB per frame, mean: tracks "
              f"{np.mean(need_t):.1f}, zero {np.mean(need_z):.1f}; mean PSNR tracks {_mean_psnr(rows_t):.2f}, "
              f"zero {_mean_psnr(rows_z):.2f}")


def _bench_pose(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``pose``: every 2nd frame's pose perturbed, gate open; pose error before/after refinement."""
    n = min(args.frames, 20)
    sc = SyntheticScene(SynthConfig(frames=n, width=W, height=H, deform="none", motion="moving"))
    pert = _perturbations(n)
    gate = [t in pert for t in range(n)]
    rows = run_sequence(sc, _derived_config(base), n, gate=gate, perturb=pert)
    sel = [r for r in rows if r["t"] in pert]
    e0t = np.mean([r["err_t0_mm"] for r in sel])
    e1t = np.mean([r["err_t1_mm"] for r in sel])
    e0r = np.mean([r["err_r0_deg"] for r in sel])
    e1r = np.mean([r["err_r1_deg"] for r in sel])
    res["pose"] = {"trans_mm_before": e0t, "trans_mm_after": e1t, "rot_deg_before": e0r, "rot_deg_after": e1r,
                   "reduction_trans": 1 - e1t / e0t, "reduction_rot": 1 - e1r / e0r, "rows": rows}
    md.append(f"- pose refinement (rigid, {len(sel)} perturbed frames of {n}): translation {e0t:.3f} → {e1t:.3f} mm "
              f"(−{100 * (1 - e1t / e0t):.0f} %), rotation {e0r:.3f} → {e1r:.3f}° (−{100 * (1 - e1r / e0r):.0f} %)")


def _bench_long(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``long``: tool + intermittent over ``--long-frames``, ms/frame per 20-frame block, peak RSS."""
    n = args.long_frames
    sc = SyntheticScene(SynthConfig(frames=n, width=W, height=H, deform="tool", motion="intermittent"))
    gate = sc.camera_moving()
    t0 = time.perf_counter()
    rows = run_sequence(sc, _derived_config(base), n, gate=gate)
    wall = time.perf_counter() - t0
    blocks = []
    for b in range(1, n, 20):
        blk = rows[b:b + 20]
        blocks.append({"frames": f"{b}-{b + len(blk) - 1}",
                       "ms_per_frame": 1e3 * float(np.mean([r["seconds"] for r in blk])),
                       "n_gaussians_end": blk[-1]["n"], "anchors_end": blk[-1]["anchors"],
                       "mean_psnr": float(np.mean([r["psnr"] for r in blk])),
                       # the refined pose against the GT prior it started from (0 on frozen frames)
                       "max_pose_err_mm": float(max(r["err_t1_mm"] for r in blk)),
                       "max_pose_err_deg": float(max(r["err_r1_deg"] for r in blk))})
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    res["long"] = {"blocks": blocks, "first_frame_s": rows[0]["seconds"], "peak_rss_mb": peak_mb,
                   "wall_s": wall, "median_ms": 1e3 * float(np.median([r["seconds"] for r in rows[1:]])),
                   "max_gaussians": int(max(r["n"] for r in rows)), "rows": rows}
    md.append(f"- long run, tool + intermittent, {n} frames (gate = camera moving): first frame "
              f"{rows[0]['seconds']:.1f} s, median {res['long']['median_ms']:.0f} ms/frame, "
              f"peak RSS {peak_mb:.0f} MB "
              f"(whole process, scene generator included), max {res['long']['max_gaussians']} Gaussians")
    md.append("  | frames | ms/frame | Gaussians | anchors | mean PSNR | max pose error mm / deg |")
    md.append("  |---|---|---|---|---|---|")
    for b in blocks:
        md.append(f"  | {b['frames']} | {b['ms_per_frame']:.0f} | {b['n_gaussians_end']} | {b['anchors_end']} | "
                  f"{b['mean_psnr']:.2f} | {b['max_pose_err_mm']:.2f} / {b['max_pose_err_deg']:.2f} |")


def map_tracks(sc, cfg, frames, *, gate=None, bind_k=3, bind_radius=2e-3):
    """3D tracking through the map (the predecessor's point-tracking evaluation, on GT tracks).

    After frame 0, every GT track point visible there is bound to its ``bind_k`` nearest Gaussians (deformed
    centres, within ``bind_radius`` m); at frame t its position is the median of those Gaussians' deformed
    centres (the ones still in the map), scored against the GT point where it is visible. Gaussians are
    followed through pruning by an id that :class:`GaussianModel`'s ``append``/``keep`` carry (patched here).
    Returns per-frame rows: ``err_mm`` (mean 3D error), ``disp_err_mm`` (mean error of the displacement since
    frame 0: the binding's offset from the point cancels), ``field_err_mm`` (the same for the anchors'
    deformation field read at the point's canonical position: what the deformation tracks, whatever the
    Gaussians there do), ``motion_mm`` (mean GT displacement since frame 0:
    the displacement error of a map that does not deform), ``lost`` (the share of points whose Gaussians all
    went), ``n`` (points scored), ``psnr``.
    """
    from scipy.spatial import cKDTree

    from t2m.mapping import gaussians as G

    ids: dict[int, np.ndarray] = {}
    append0, keep0 = G.GaussianModel.append, G.GaussianModel.keep

    def append(self, params, frame=0):
        n0 = len(self.means)
        n = append0(self, params, frame)
        cur = ids.get(id(self), np.zeros(0, np.int64))
        nxt = int(cur.max()) + 1 if len(cur) else 0
        ids[id(self)] = np.concatenate([cur[:n0], np.arange(nxt, nxt + n)])
        return n

    def keep(self, mask):
        keep0(self, mask)
        ids[id(self)] = ids[id(self)][mask.cpu().numpy()]

    G.GaussianModel.append, G.GaussianModel.keep = append, keep

    def field(P):
        if m.deformation.n_anchors == 0:
            return np.zeros_like(P)
        return m.deformation.state_at(P)[0].double().cpu().numpy()

    try:
        m = Mapper(sc.K, sc.width, sc.height, cfg)
        rows, prev, bound, P0 = [], None, None, None
        for t in range(frames):
            f = sc.render(t, tracks=True)
            g = bool(gate[t]) if gate is not None else False
            r = m.process(t, f.left, f.depth_left, f.mask_left, f.T_w_c, g, None if prev is None else _corr(prev, f))
            prev = f
            with torch.no_grad():
                means = m._deformed()[0].double().cpu().numpy()
            gid = ids[id(m.gaussians)]
            if len(gid) != len(m.gaussians):  # a frame restored after a non-finite loss bypasses append/keep
                raise RuntimeError(f"map_tracks: frame {t}: the Gaussian ids went out of step ({r.status})")
            if t == 0:
                vis = f.tracks["visible"]
                d, nn = cKDTree(means).query(f.tracks["points_3d"][vis], bind_k)
                ok = (d <= bind_radius).all(1)
                sel = np.nonzero(vis)[0][ok]
                bound, P0 = gid[nn[ok]], f.tracks["points_3d"][sel]
                pts, pos0 = sel, np.median(means[nn[ok]], 1)
                xc = P0 - field(P0)  # the points' canonical positions (as Mapper._canonical)
                f0 = field(xc)
                continue
            fdisp = field(xc) - f0
            pos = np.full((len(pts), 3), np.nan)
            where = {int(k): i for i, k in enumerate(gid)}
            for j, b in enumerate(bound):
                alive = [where[int(k)] for k in b if int(k) in where]
                if alive:
                    pos[j] = np.median(means[alive], 0)
            gt = f.tracks["points_3d"][pts]
            ok = f.tracks["visible"][pts] & np.isfinite(pos[:, 0])
            rows.append({"t": t, "n": int(ok.sum()), "psnr": r.psnr,
                         "err_mm": 1e3 * float(np.linalg.norm(pos[ok] - gt[ok], axis=1).mean()),
                         "disp_err_mm": 1e3 * float(np.linalg.norm((pos[ok] - pos0[ok]) - (gt[ok] - P0[ok]),
                                                                   axis=1).mean()),
                         "field_err_mm": 1e3 * float(np.linalg.norm(fdisp[ok] - (gt[ok] - P0[ok]), axis=1).mean()),
                         "motion_mm": 1e3 * float(np.linalg.norm(P0[ok] - gt[ok], axis=1).mean()),
                         "lost": float(1.0 - np.isfinite(pos[:, 0]).mean())})
        return rows
    finally:
        G.GaussianModel.append, G.GaussianModel.keep = append0, keep0


def _bench_maptrack(args, W: int, H: int, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``maptrack``: 3D tracking through the deformed map (:func:`map_tracks`), breathing and tool
    deformation, intermittent camera, GT poses, the gate from the camera motion."""
    res["maptrack"] = {}
    md.append(f"- tracking through the map ({args.frames} frames, GT poses, GT tracks bound to the 3 nearest "
              "Gaussians after frame 0): mean 3D error / mean GT motion since frame 0, mm, and PSNR")
    md.append("  | deformation | displacement error mm (Gaussians) | (field) | motion mm | "
              "displacement error, last 10 frames | position error mm | lost | mean PSNR |")
    md.append("  |---|---|---|---|---|---|---|---|")
    for deform in ("breathing", "tool"):
        sc = SyntheticScene(SynthConfig(frames=args.frames, width=W, height=H, deform=deform,
                                        motion="intermittent"))
        rows = map_tracks(sc, _derived_config(base), args.frames, gate=sc.camera_moving())
        de = float(np.mean([r["disp_err_mm"] for r in rows]))
        fe = float(np.mean([r["field_err_mm"] for r in rows]))
        e = float(np.mean([r["err_mm"] for r in rows]))
        mo = float(np.mean([r["motion_mm"] for r in rows]))
        last = float(np.mean([r["disp_err_mm"] for r in rows[-10:]]))
        res["maptrack"][deform] = {"disp_err_mm": de, "field_err_mm": fe, "err_mm": e, "motion_mm": mo,
                                   "disp_err_last10_mm": last, "lost": rows[-1]["lost"],
                                   "mean_psnr": _mean_psnr(rows), "rows": rows}
        md.append(f"  | {deform} | {de:.3f} | {fe:.3f} | {mo:.3f} | {last:.3f} | {e:.3f} | {rows[-1]['lost']:.2f} | "
                  f"{_mean_psnr(rows):.2f} |")


# ---------------------------------------------------------------------------- profile (issue 11)
# One mapping iteration of Mapper._iterate (joint: Gaussians + deformation + δξ, the gate open),
# cut into stages: each stage's outputs are detached into fresh leaves, so the backward runs stage
# by stage too and every stage's forward and backward are timed apart (same ops as uncut).

def _cut(x: torch.Tensor) -> torch.Tensor:
    return x.detach().requires_grad_(x.requires_grad)


def _backward(pairs) -> None:
    """Backward from the source side of each (source, cut leaf) pair with the leaf's gradient."""
    pairs = [(a, b.grad) for a, b in pairs if b.grad is not None and a.requires_grad]
    if pairs:
        torch.autograd.backward([a for a, _ in pairs], [b for _, b in pairs])


class _Clock:
    """Per-stage wall and CPU (process) time, milliseconds, over the timed iterations."""

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = {}
        self.cpu: dict[str, list[float]] = {}
        self._t = (0.0, 0.0)

    def start(self) -> None:
        self._t = (time.perf_counter(), time.process_time())

    def lap(self, name: str) -> None:
        w, c = time.perf_counter(), time.process_time()
        self.wall.setdefault(name, []).append(1e3 * (w - self._t[0]))
        self.cpu.setdefault(name, []).append(1e3 * (c - self._t[1]))
        self._t = (w, c)


def _profile_mapper(W: int, H: int, n: int, seed: int = 0):
    """A mapper seeded from frame 0 of the tool scene (few iterations), cut to ``n`` Gaussians; frame-1 targets."""
    from t2m.mapping.mapper import _Frame
    sc = SyntheticScene(SynthConfig(frames=2, width=W, height=H, deform="tool", motion="intermittent", seed=seed))
    f0, f1 = sc.render(0), sc.render(1)
    stride = max(1, int(np.sqrt(W * H * 0.8 / (1.3 * n))))  # enough candidates on the tissue
    m = Mapper(sc.K, W, H, MappingConfig(iterations_first=2, seed_stride=stride))
    m.process(0, f0.left, f0.depth_left, f0.mask_left, f0.T_w_c, False)
    g = m.gaussians
    if len(g) > n:
        keep = torch.zeros(len(g), dtype=torch.bool)
        keep[torch.randperm(len(g), generator=torch.Generator().manual_seed(seed))[:n]] = True
        g.keep(keep)
        m.deformation.prune(keep)
    fr = _Frame(1, f1.left.astype(np.float32), f1.depth_left.astype(np.float32), f1.mask_left,
                f1.mask_left & (f1.depth_left > 0), f1.mask_left, f1.T_w_c, time.perf_counter())
    return m, fr


def _profile_iteration(m, tg, opt, delta_xi, ref, freeze, clock: _Clock | None) -> None:
    from t2m.mapping import rasterizer as rz
    g, lap = m.gaussians, (clock.lap if clock else (lambda name: None))
    if clock:
        clock.start()
    opt.zero_grad(set_to_none=True)
    T_leaf_src = m._pose(delta_xi, tg.T_c_w_init)
    means_src, quats_src = m._deformed()
    colors_src = g.colors()
    T_c_w, means, quats, colors = (_cut(x) for x in (T_leaf_src, means_src, quats_src, colors_src))
    lap("deform + pose (fwd)")
    proj_src = rz._project(means, quats, g.log_scales, g.opacity_logits, m._K_t, T_c_w, m.width, m.height,
                           rz.DEFAULT_NEAR, True)
    proj = rz.Projection(*(_cut(x) if x.dtype.is_floating_point else x for x in
                           (proj_src.means2d, proj_src.conics, proj_src.opacity, proj_src.depth,
                            proj_src.radii, proj_src.rect)))
    lap("projection (fwd)")
    bins = rz._bin(proj, m.width, m.height, True)
    lap("binning")
    out_src = rz._composite(proj, bins, colors, torch.zeros(3), m.width, m.height, True)
    out = rz.RenderResult(rgb=_cut(out_src.rgb), depth=_cut(out_src.depth), alpha=_cut(out_src.alpha),
                          depth_sum=out_src.depth_sum, radii=out_src.radii, means2d=proj.means2d,
                          backend=out_src.backend, n_pairs=out_src.n_pairs)
    lap("compositing (fwd)")
    parts = m._loss(tg, out, T_c_w, delta_xi=delta_xi, track=None, ref=ref, silhouette=False)
    loss = sum(parts.values())
    lap("losses (fwd)")
    loss.backward()
    lap("losses (bwd)")
    _backward([(out_src.rgb, out.rgb), (out_src.depth, out.depth), (out_src.alpha, out.alpha)])
    lap("compositing (bwd)")
    _backward([(proj_src.means2d, proj.means2d), (proj_src.conics, proj.conics), (proj_src.opacity, proj.opacity),
               (proj_src.depth, proj.depth)])
    lap("projection (bwd)")
    _backward([(T_leaf_src, T_c_w), (means_src, means), (quats_src, quats), (colors_src, colors)])
    lap("deform + pose (bwd)")
    m._freeze_gradients(freeze)
    opt.step()
    lap("Adam step")
    with torch.no_grad():
        vis = out.radii > 0
        g.visits += vis.to(torch.int64)
        g.last_seen[vis] = tg.frame
    terms = {k: float(v.detach()) for k, v in parts.items()}  # what _iterate reports (a host sync on a GPU)
    terms["total"] = float(loss.detach())
    lap("bookkeeping + host sync")


def _profile_case(W: int, H: int, n: int, reps: int, warmup: int) -> dict:
    """Per-stage medians of one cut iteration, the uncut ``_iterate`` per iteration, and the per-frame steps."""
    m, fr = _profile_mapper(W, H, n)
    tg = m._targets(fr)
    res: dict = {"width": W, "height": H, "n_gaussians": len(m.gaussians), "anchors": m.deformation.n_anchors}

    def setup():
        delta_xi = torch.zeros(6, dtype=m.dtype, requires_grad=True)
        ref = m._anchor_reference()
        groups = m._scene_groups() + m._deformation_groups()
        groups.append({"params": [delta_xi], "lr": m.cfg.lr_pose_joint, "name": "delta_xi"})
        opt = m._adam(groups)
        freeze = 1.0 - torch.sigmoid(m.cfg.freeze_slope * (m.gaussians.visits.to(m.dtype) - m.cfg.freeze_visits))
        return opt, delta_xi, ref, freeze

    snap = m._snapshot()
    opt, delta_xi, ref, freeze = setup()
    clock = _Clock()
    for i in range(warmup + reps):
        _profile_iteration(m, tg, opt, delta_xi, ref, freeze, clock if i >= warmup else None)
    res["stages_ms"] = {k: float(np.median(v)) for k, v in clock.wall.items()}
    res["stages_cpu_ms"] = {k: float(np.median(v)) for k, v in clock.cpu.items()}
    res["stages_sum_ms"] = float(sum(res["stages_ms"].values()))
    # the real loop, uncut: Mapper._iterate over `reps` iterations
    m._restore(snap)
    snap = m._snapshot()
    opt, delta_xi, ref, _ = setup()
    m._iterate(tg, opt, warmup, delta_xi=delta_xi, track=None, ref=ref, mapping=True)
    t0, c0 = time.perf_counter(), time.process_time()
    _, _, ran = m._iterate(tg, opt, reps, delta_xi=delta_xi, track=None, ref=ref, mapping=True)
    # per iteration run: the plateau and floor rules may stop the loop before `reps`
    res["iterate_ms"] = 1e3 * (time.perf_counter() - t0) / ran
    res["iterate_cpu_ms"] = 1e3 * (time.process_time() - c0) / ran
    res["iterate_steps"] = ran
    m._restore(snap)
    # per frame, not per iteration: growth (a render, candidates, kNN, binding), pruning, the final render
    t0 = time.perf_counter()
    res["n_added"] = m._grow(fr, tg, None)
    res["grow_ms"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    res["n_pruned"] = m._prune()
    res["prune_ms"] = 1e3 * (time.perf_counter() - t0)
    t0 = time.perf_counter()
    m._final_render(tg, tg.T_c_w_init)
    res["final_render_ms"] = 1e3 * (time.perf_counter() - t0)
    return res


def _bench_profile(args, base: MappingConfig, res: dict, md: list[str]) -> None:
    """Case ``profile``: the cost of one mapper iteration by stage (docs/mapper.md, "Cost of one iteration")."""
    from t2m.mapping import rasterizer as rz
    from t2m.mapping.rasterizer import cpu as rz_cpu
    sizes = [tuple(int(v) for v in s.split("x")) for s in args.profile_sizes.split(",")]
    counts = [int(v) for v in args.profile_gaussians.split(",")]
    variants = args.profile_variants.split(",")
    rows = []
    for W, H in sizes:
        for n in counts:
            for variant in variants:
                rz._FUSED_PROJECTION["on"] = rz_cpu.FUSED_DEFORM["on"] = variant == "fused"
                try:
                    r = _profile_case(W, H, n, args.profile_reps, 2)
                finally:
                    rz._FUSED_PROJECTION["on"] = rz_cpu.FUSED_DEFORM["on"] = True
                r["variant"] = variant
                rows.append(r)
                print(f"profile {W}x{H} N={r['n_gaussians']} {variant}: iterate {r['iterate_ms']:.1f} ms "
                      f"(cpu {r['iterate_cpu_ms']:.1f}), stages {r['stages_sum_ms']:.1f} ms", flush=True)
    res["profile"] = rows
    stages = list(rows[0]["stages_ms"])
    head = [f"{r['width']}x{r['height']} N={r['n_gaussians']} {r['variant']}" for r in rows]
    md.append(f"- cost of one mapper iteration, ms (median of {args.profile_reps}, {torch.get_num_threads()} "
              f"threads, load {os.getloadavg()[0]:.1f}; wall, in brackets process CPU time):")
    md.append("  | stage | " + " | ".join(head) + " |")
    md.append("  |---|" + "---|" * len(rows))
    for s in stages:
        md.append(f"  | {s} | " + " | ".join(f"{r['stages_ms'][s]:.2f} ({r['stages_cpu_ms'][s]:.2f})"
                                             for r in rows) + " |")
    md.append("  | sum of stages | " + " | ".join(f"{r['stages_sum_ms']:.1f}" for r in rows) + " |")
    md.append("  | `_iterate`, uncut, per iteration | " + " | ".join(
        f"{r['iterate_ms']:.1f} ({r['iterate_cpu_ms']:.1f})" for r in rows) + " |")
    for key, label in (("grow_ms", "per frame: grow"), ("prune_ms", "per frame: prune"),
                       ("final_render_ms", "per frame: final render")):
        md.append(f"  | {label} | " + " | ".join(f"{r[key]:.1f}" for r in rows) + " |")


def main() -> int:
    args = _parse_args()
    logging.basicConfig(level=logging.WARNING)
    W, H = (int(v) for v in args.size.split("x"))
    only = set(args.only.split(","))
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    res: dict = {"size": args.size, "threads": torch.get_num_threads(), "load_before": os.getloadavg()}
    base = _base_config(args)
    res["config"] = base.__dict__.copy()
    md = [f"# bench_mapper ({args.size}, {torch.get_num_threads()} threads, load {os.getloadavg()[0]:.2f})", ""]

    if "rigid" in only:
        _bench_rigid(args, W, H, base, res, md)
    if "tool" in only or "init" in only:
        sc = SyntheticScene(SynthConfig(frames=args.frames, width=W, height=H, deform="tool", motion="intermittent"))
        cache = [sc.render(t, tracks=True) for t in range(args.frames)]
        if "tool" in only:
            _bench_tool(args, sc, cache, base, res, md)
        if "init" in only:
            _bench_init(args, sc, cache, base, res, md)
    if "pose" in only:
        _bench_pose(args, W, H, base, res, md)
    if "long" in only:
        _bench_long(args, W, H, base, res, md)
    if "maptrack" in only:
        _bench_maptrack(args, W, H, base, res, md)
    if "profile" in only:
        _bench_profile(args, base, res, md)
    res["load_after"] = os.getloadavg()
    (out_dir / "bench_mapper.json").write_text(json.dumps(res, indent=1, default=float))
    (out_dir / "bench_mapper.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
