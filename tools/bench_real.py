"""The mapper on real stereo footage (issue 17): sharpness, training-view and held-out PSNR/SSIM, s/frame.

    python tools/bench_real.py [DATA] --out DIR [--size 320x240] [--holdout 8] [--end N]
                               [--no-gate] [--config configs/real.yaml] [--set mapping.iterations=60 ...]
                               [--strips 1,5,9] [--label NAME] [--probe [--probe-steps 100]]

Runs ``t2m run`` (the :class:`t2m.pipeline.Pipeline`, in-process) on DATA
(default ``/work/shared/data/hamlyn6``) into ``DIR/ws`` with every
``--holdout``-th frame held out of the mapping optimisation
(``run.holdout_every``: the front end still gives it a pose, the mapper renders
it there without optimising on it; the EndoNeRF-style test split), and
reports per frame, on tissue pixels:

- ``psnr`` / ``ssim``: the render at the frame's final pose against its input
  (training views: after the frame's optimisation; held-out views: the map as
  it stands, at the front end's pose);
- ``sharp``: :func:`t2m.eval.image_metrics.gradient_energy_ratio` of the
  render to the input (1 = as sharp as the input; PSNR rewards blur on real
  tissue, this does not);
- ``sharp_1px``: the same ratio after a Gaussian blur of σ 1 px of both
  (structure at 1 px and coarser; sensor noise and interlacing drop out), and
  ``sharp_input_05``: the ratio a blur of σ 0.5 px of the *input itself* scores
  against the input (what ``sharp`` gives a render as sharp as the input up to
  half a pixel: the scale of the ≥ 0.7 bar of issue 17);
- ``holes``: the fraction of tissue pixels the render leaves transparent
  (alpha < 0.5: unseeded, newly seen area);
- ``iters``: mapper iterations run; ``s``: wall seconds of the frame.

With ``--probe``, each held-out frame also gets what its PSNR is made of:
``psnr_aligned`` after :meth:`~t2m.mapping.mapper.Mapper.align_pose` (``--probe-steps``
Adam steps on the pose alone against the frozen map; ``align_mm`` / ``align_deg`` how far
it moved), ``psnr_dz`` the best over poses moved ±4 … ±40 mm (steps of 4) along the camera axis
(``dz_mm`` where), ``psnr_affine`` after a per-channel gain and offset fitted to the
input (exposure), and ``psnr_centre`` / ``psnr_edge`` on the middle half of the image (in x
and y) and the rest, with ``edge_share`` the edge's share of the squared error.

Writes ``DIR/bench_real.json`` (per frame + summary; ``DIR/bench_real.partial.json``
holds the rows so far while it runs) and, for the ``--strips``
frames, ``DIR/strips/NNNNNN.png``: input | depth (turbo, near = warm) | render.
Timings are wall clock on whatever machine runs it: report the load with them.
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # before torch: idle OpenMP threads must not spin

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

DEFAULT_DATA = "/work/shared/data/hamlyn6"


def _depth_colour(depth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB: turbo over the 2nd-98th percentile of the valid depth, black where invalid."""
    import cv2

    ok = depth > 0
    out = np.zeros((*depth.shape, 3), np.uint8)
    if not ok.any():
        return out
    lo, hi = np.percentile(depth[ok], [2, 98])
    x = np.clip((hi - depth) / max(hi - lo, 1e-9), 0, 1)  # near = 1 (warm)
    col = cv2.applyColorMap((x * 255).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]
    out[ok] = col[ok]
    out[~mask] //= 3
    return out


class Recorder:
    """The per-frame figures of a run, from ``Pipeline.stage.last`` after each frame."""

    def __init__(self, pipe, strips: set[int], strip_dir: Path, partial: Path | None = None,
                 probe_steps: int | None = None):
        self.pipe, self.strips, self.strip_dir, self.partial = pipe, strips, strip_dir, partial
        self.probe_steps = probe_steps
        self.rows: list[dict] = []

    def __call__(self, rec) -> None:
        self._record(rec)
        if self.partial is not None:  # the rows so far, so that a long run cut short still leaves its figures
            self.partial.write_text(json.dumps(self.rows, indent=1, default=float))

    def _record(self, rec) -> None:
        from t2m.eval.image_metrics import gradient_energy_ratio, masked_psnr, masked_ssim

        stage = self.pipe.stage
        t, frame, res = stage.last if stage.last is not None else (None, None, None)
        row = {"frame": rec.frame, "status": rec.status, "gate": rec.gate, "s": rec.seconds.get("total", np.nan),
               "mapping_s": rec.seconds.get("mapping", np.nan), "n_gaussians": rec.n_gaussians}
        if t != rec.frame:  # not mapped (skipped by keyframing)
            self.rows.append(row)
            return
        held = not hasattr(res, "render")
        if held:
            rgb, T_w_c, iters = res, self.pipe.odometry_poses[t], 0
        else:
            rgb, T_w_c, iters = res.render, res.T_w_c, res.iterations
        mask = np.ones(frame.left.shape[:2], bool) if frame.mask is None else np.asarray(frame.mask, bool)
        row["kind"] = "heldout" if held else ("first" if str(res.status) == "first" else "train")
        row["iters"] = int(iters)
        if rgb is None or not mask.any():
            self.rows.append(row)
            return
        alpha = stage.mapper.render(T_w_c)["alpha"]
        row.update(psnr=masked_psnr(rgb, frame.left, mask), ssim=masked_ssim(rgb, frame.left, mask),
                   sharp=gradient_energy_ratio(rgb, frame.left, mask),
                   sharp_1px=gradient_energy_ratio(_blur(rgb, 1.0), _blur(frame.left, 1.0), mask),
                   sharp_input_05=gradient_energy_ratio(_blur(frame.left, 0.5), frame.left, mask),
                   holes=float((alpha[mask] < 0.5).mean()))
        if held and self.probe_steps is not None:
            row.update(probe_holdout(stage.mapper, frame.left, mask, T_w_c, rgb, self.probe_steps))
        self.rows.append(row)
        if rec.frame in self.strips:
            self._strip(rec.frame, frame.left, mask, rgb)

    def _strip(self, t: int, image: np.ndarray, mask: np.ndarray, rgb: np.ndarray) -> None:
        from t2m.imageops import to_uint8
        from t2m.io.depth import read_workspace_depth
        from t2m.io.workspace import atomic_write_image

        try:
            depth = read_workspace_depth(self.pipe.ws.root, t)
        except Exception:  # noqa: BLE001 (a frame without a saved depth map: a black panel)
            depth = np.zeros(image.shape[:2], np.float32)
        sep = np.full((image.shape[0], 4, 3), 255, np.uint8)
        strip = np.concatenate([to_uint8(image), sep, _depth_colour(depth, mask), sep, to_uint8(rgb)], 1)
        self.strip_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_image(self.strip_dir / f"{t:06d}.png", strip)


def probe_holdout(mapper, image: np.ndarray, mask: np.ndarray, T_w_c: np.ndarray, rgb: np.ndarray,
                  steps: int) -> dict:
    """What a held-out frame's PSNR is made of: pose (aligned, moved along the axis), exposure, the image's edge."""
    from t2m.eval.image_metrics import masked_psnr
    from t2m.geometry.se3 import pose_distance, se3_exp

    image = np.asarray(image, np.float32)
    out: dict = {}
    T = mapper.align_pose(image, mask, T_w_c, steps)
    out["psnr_aligned"] = masked_psnr(mapper.render(T)["rgb"], image, mask)
    d_t, d_r = pose_distance(T, T_w_c)
    out["align_mm"], out["align_deg"] = float(d_t * 1e3), float(np.degrees(d_r))
    best = (-np.inf, 0.0)
    for dz in [d for d in range(-40, 41, 4) if d]:
        p = masked_psnr(mapper.render(T_w_c @ se3_exp(np.r_[0, 0, dz * 1e-3, 0, 0, 0]))["rgb"], image, mask)
        best = max(best, (p, float(dz)))
    out["psnr_dz"], out["dz_mm"] = best
    fit = np.empty_like(rgb, dtype=np.float64)
    for c in range(3):
        A = np.c_[rgb[..., c][mask], np.ones(int(mask.sum()))]
        gain, offset = np.linalg.lstsq(A, image[..., c][mask].astype(np.float64), rcond=None)[0]
        fit[..., c] = gain * rgb[..., c] + offset
    out["psnr_affine"] = masked_psnr(np.clip(fit, 0, 1).astype(np.float32), image, mask)
    H, W = mask.shape
    centre = np.zeros_like(mask)
    centre[H // 4:H - H // 4, W // 4:W - W // 4] = True
    err = ((np.asarray(rgb, np.float64) - image) ** 2).mean(axis=2)
    out["psnr_centre"] = masked_psnr(rgb, image, mask & centre) if (mask & centre).any() else float("nan")
    out["psnr_edge"] = masked_psnr(rgb, image, mask & ~centre) if (mask & ~centre).any() else float("nan")
    out["edge_share"] = float(err[mask & ~centre].sum() / max(err[mask].sum(), 1e-30))
    return out


def _blur(image: np.ndarray, sigma: float) -> np.ndarray:
    """A Gaussian blur of σ ``sigma`` px of a float image (``cv2.GaussianBlur``, reflected border)."""
    import cv2

    return cv2.GaussianBlur(np.asarray(image, np.float32), (0, 0), sigma)


PROBE_KEYS = ("psnr_aligned", "psnr_dz", "psnr_affine", "psnr_centre", "psnr_edge", "edge_share")


def summarise_rows(rows: list[dict]) -> dict:
    def pick(kind: tuple[str, ...], key: str) -> np.ndarray:
        return np.array([r[key] for r in rows if r.get("kind") in kind and np.isfinite(r.get(key, np.nan))])

    out: dict = {"frames": len(rows)}
    for name, kinds in (("train", ("first", "train")), ("later", ("train",)), ("heldout", ("heldout",))):
        for key in ("psnr", "ssim", "sharp", "sharp_1px", "sharp_input_05", "holes", *PROBE_KEYS):
            v = pick(kinds, key)
            if len(v):
                out[f"{name}_{key}_mean"] = float(v.mean())
                out[f"{name}_{key}_min"] = float(v.min())
    s = np.array([r["s"] for r in rows[1:]] or [np.nan])
    out["s_per_frame_median"] = float(np.nanmedian(s))
    out["s_per_frame_mean"] = float(np.nanmean(s))
    it = pick(("train",), "iters")
    out["iters_mean"] = float(it.mean()) if len(it) else float("nan")
    out["gate_open"] = int(sum(r["gate"] for r in rows))
    return out


def _fmt(x, spec: str) -> str:
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)


def print_table(rows: list[dict], summary: dict, label: str) -> None:
    print(f"{label}: per frame (tissue pixels)")
    print(f"{'frame':>5} {'kind':>7} {'gate':>4} {'psnr':>6} {'ssim':>6} {'sharp':>6} {'s1px':>6} {'in05':>6} "
          f"{'holes':>6} {'iters':>5} {'s':>6}  status")
    for r in rows:
        print(f"{r['frame']:5d} {r.get('kind', '-'):>7} {r['gate']:4d} {_fmt(r.get('psnr'), '6.2f')} "
              f"{_fmt(r.get('ssim'), '6.3f')} {_fmt(r.get('sharp'), '6.3f')} {_fmt(r.get('sharp_1px'), '6.3f')} "
              f"{_fmt(r.get('sharp_input_05'), '6.3f')} {_fmt(r.get('holes'), '6.3f')} "
              f"{r.get('iters', 0):5d} {_fmt(r['s'], '6.2f')}  {r['status']}")
    probed = [r for r in rows if "psnr_aligned" in r]
    if probed:
        print(f"{label}: held-out frames probed (PSNR dB at the front end's pose, aligned, best along the axis, "
              "exposure-fitted, centre half, edge)")
        for r in probed:
            print(f"{r['frame']:5d}  {r['psnr']:6.2f}  aligned {r['psnr_aligned']:6.2f} ({r['align_mm']:.2f} mm, "
                  f"{r['align_deg']:.2f} deg)  axis {r['psnr_dz']:6.2f} ({r['dz_mm']:+.0f} mm)  "
                  f"exposure {r['psnr_affine']:6.2f}  centre {r['psnr_centre']:6.2f}  edge {r['psnr_edge']:6.2f} "
                  f"({100 * r['edge_share']:.0f} % of the error)")
    print(f"{label}: " + ", ".join(f"{k} {_fmt(v, '.3f') if isinstance(v, float) else v}"
                                   for k, v in summary.items()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("data", nargs="?", default=DEFAULT_DATA)
    ap.add_argument("--out", required=True, help="output folder (the workspace goes in OUT/ws)")
    ap.add_argument("--size", default=None, help="processing size WxH (default: native)")
    ap.add_argument("--holdout", type=int, default=8, help="hold every K-th frame out (0 = none)")
    ap.add_argument("--end", type=int, default=None, help="stop before this frame")
    ap.add_argument("--no-gate", action="store_true", help="refine the pose on every frame (mapping.no_gating)")
    ap.add_argument("--config", default=None, help="a configuration overlay (e.g. configs/real.yaml)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--strips", default="1,5,8,9,16", help="frames to save input|depth|render strips of")
    ap.add_argument("--label", default="bench_real")
    ap.add_argument("--probe", action="store_true",
                    help="held-out frames: PSNR after pose alignment, along the axis, exposure-fitted, centre/edge")
    ap.add_argument("--probe-steps", type=int, default=100, help="pose-alignment steps of --probe")
    args = ap.parse_args(argv)

    from t2m.cli.common import parse_size
    from t2m.config import load_config
    from t2m.pipeline import Pipeline

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    cfg = load_config(args.config, args.overrides)
    cfg.run.holdout_every = int(args.holdout)
    cfg.run.checkpoint_every = 0
    if args.no_gate:
        cfg.mapping.no_gating = True
        cfg.odometry.use_gate = False
    cfg.validate()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    size = parse_size(args.size) if args.size else None
    pipe = Pipeline(args.data, out / "ws", cfg, size=size, end=args.end, overwrite=True)
    strips = {int(s) for s in args.strips.split(",") if s.strip()}
    rec = Recorder(pipe, strips, out / "strips", partial=out / "bench_real.partial.json",
                   probe_steps=args.probe_steps if args.probe else None)
    t0 = time.perf_counter()
    run_summary = pipe.run(on_frame=rec)
    wall = time.perf_counter() - t0
    summary = summarise_rows(rec.rows)
    summary["wall_s"] = wall
    summary["load"] = os.getloadavg()[0]
    print_table(rec.rows, summary, args.label)
    doc = {"label": args.label, "data": str(args.data), "size": args.size, "holdout": args.holdout,
           "no_gate": bool(args.no_gate), "config": args.config, "overrides": args.overrides, "summary": summary,
           "run_summary": run_summary, "frames": rec.rows}
    (out / "bench_real.json").write_text(json.dumps(doc, indent=1, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
