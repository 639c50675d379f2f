"""The front end on a real stereo sequence without ground truth: gate vs labels, alignment, motion vs depth.

Runs :class:`t2m.chain.FrontEnd` (default configuration unless ``--set``) over a
real sequence (e.g. /work/shared/data/hamlyn6) and prints, per frame pair: the
tracks seeded / lost / paired, the pairs with valid depth in both frames, the
alignment's inliers, the status and the gate against a label file
(``frame,moving`` with 1 / 0 / -1 = unsure: tools/hamlyn6_labels.csv), and two
forward motions: the front end's (the relative pose's translation along the
previous camera's optical axis) and the depth-implied one (minus the change of
the median depth between the frames, as the camera moving forward brings the
tissue closer). Prints the gate accuracy on the labelled frames, the number of
moving pairs whose alignment failed, and the correlation of the two forward
motions over the pairs the gate opened; writes JSON. Asserts nothing.

    python tools/bench_real_frontend.py /work/shared/data/hamlyn6 --size 640x480 --out bench_out
"""

from __future__ import annotations

import _here  # noqa: F401, E402  (this checkout's t2m, also in subprocesses: tools/_here.py)

import argparse
import json
import logging
import sys
from pathlib import Path

import numpy as np


def read_labels(path: Path | None) -> dict[int, int]:
    if path is None or not path.is_file():
        return {}
    rows = [line.split(",") for line in path.read_text().splitlines()[1:] if line.strip()]
    return {int(f): int(m) for f, m in rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data")
    p.add_argument("--size", default=None, help="WxH (default: the sequence's own)")
    p.add_argument("--labels", default=str(Path(__file__).with_name("hamlyn6_labels.csv")))
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--out", default="bench_out")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from t2m.chain import FrontEnd
    from t2m.config import load_config

    size = tuple(int(v) for v in args.size.split("x")) if args.size else None
    labels = read_labels(Path(args.labels) if args.labels else None)
    cfg = load_config(None, args.overrides)
    rows, prev_med = [], None
    with FrontEnd.open(args.data, cfg, size=size) as fe:
        scale, border = getattr(fe, "scale", None), getattr(fe, "border", None)  # (older trees: neither)
        info = {"size": list(fe.size), "fB": fe.rectifier.fB,
                "scale": scale.summary() if scale is not None else None,
                "border": border.summary() if border is not None else None}
        prev_T = None
        for t in range(len(fe)):
            st = fe.step(t)
            r, c, d = st.result, st.result.correspondences, st.depth
            med = float(np.median(d[d > 0])) if (d > 0).any() else float("nan")
            T = r.T_w_c
            fwd = float((np.linalg.inv(prev_T) @ T)[2, 3]) if prev_T is not None else 0.0
            if t > 0:
                rows.append({"frame": t, "status": str(r.status), "gate": bool(r.gate.gate) if r.gate else None,
                             "reason": r.gate.reason if r.gate else "", "label": labels.get(t),
                             "seeded": c.n_seeded, "lost": c.n_lost, "pairs": len(c), "lifted": r.n_lifted,
                             "inliers": int(r.align.inliers.sum()) if r.align is not None else None,
                             "depth_valid": float((d > 0).mean()), "median_depth_m": med,
                             "forward_frontend_m": fwd, "forward_depth_m": prev_med - med})
            prev_T, prev_med = T, med
    print(f"front end on {args.data} at {info['size'][0]}x{info['size'][1]} (f*B {info['fB']:.4g} px*m)"
          f"{' with ' + ' '.join(args.overrides) if args.overrides else ''}")
    print(f"scale: {info['scale']}\nborder: {info['border']}")
    print(f"{'t':>3} {'status':<16} {'gate':>4} {'lab':>3} {'seed':>5} {'lost':>5} {'pairs':>5} {'lift':>5} "
          f"{'inl':>5} {'z med m':>8} {'fwd fe mm':>9} {'fwd depth mm':>12}")
    for r in rows:
        print(f"{r['frame']:3d} {r['status']:<16} {int(bool(r['gate'])):>4} {str(r['label']):>3} {r['seeded']:5d} "
              f"{r['lost']:5d} {r['pairs']:5d} {r['lifted']:5d} {str(r['inliers']):>5} {r['median_depth_m']:8.4f} "
              f"{1e3 * r['forward_frontend_m']:9.2f} {1e3 * r['forward_depth_m']:12.2f}")
    lab = [r for r in rows if r["label"] in (0, 1)]
    acc = float(np.mean([bool(r["gate"]) == bool(r["label"]) for r in lab])) if lab else None
    failed = [r["frame"] for r in rows if r["label"] == 1 and r["status"] != "moving"]
    opened = [r for r in rows if r["status"] == "moving"]
    corr = (float(np.corrcoef([r["forward_frontend_m"] for r in opened], [r["forward_depth_m"] for r in opened])[0, 1])
            if len(opened) > 2 else None)
    summary = {"gate_accuracy": acc, "labelled": len(lab),
               "static_opened": [r["frame"] for r in lab if r["gate"] and r["label"] == 0],
               "moving_closed": [r["frame"] for r in lab if not r["gate"] and r["label"] == 1],
               "moving_not_aligned": failed, "forward_correlation": corr, "pairs_opened": len(opened)}
    print(f"\ngate accuracy on {len(lab)} labelled pairs: {100 * acc:.1f} %" if acc is not None else "no labels")
    print(f"static pairs opened: {summary['static_opened']}; moving pairs closed: {summary['moving_closed']}; "
          f"labelled-moving pairs not aligned: {failed}")
    print(f"forward motion, front end vs depth-implied, over {len(opened)} aligned pairs: correlation "
          f"{corr:.3f}" if corr is not None else "too few aligned pairs for a correlation")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = f"bench_real_frontend_{Path(args.data).name}_{info['size'][0]}x{info['size'][1]}.json"
    (out / name).write_text(json.dumps({"args": vars(args), "info": info, "summary": summary, "rows": rows},
                                       indent=1, default=float))
    print(f"wrote {out / name}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
