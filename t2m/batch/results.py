"""The table of a batch: per sequence x setting, the median and [min-max] over seeds.

Figures of a finished cell, from its ``WS/metrics.json`` (read with
:func:`t2m.io.metrics.read_metrics`):

========= ============================================ =====================================
column    key                                          note
========= ============================================ =====================================
psnr      ``eval.images.psnr_mean_db``                 tissue pixels; without GT ``summary.psnr_mean``
ssim      ``eval.images.ssim_mean``                    tissue pixels (needs GT)
ate       ``eval.trajectory.ate_rmse_mm``              SE(3)-aligned (needs GT)
rpe       ``eval.trajectory.rpe_trans_rmse_mm``        1 frame (needs GT)
rpe_deg   ``eval.trajectory.rpe_rot_rmse_deg``         1 frame (needs GT)
s_frame   ``summary.seconds_median.total``             median seconds per frame of the run
========= ============================================ =====================================

``DIR/results.md`` (the table, the failed cells with their errors and a link to
each finished cell's ``report.html``, the page of ``t2m report``),
``results.csv`` (one row per sequence x setting: median, min, max and the
number of seeds of each figure) and ``results.json`` (every cell's figures and
state, and the rows).
"""

from __future__ import annotations

import csv
import io
import math
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from t2m.batch.engine import BatchResult
    from t2m.batch.manifest import Cell, Manifest

__all__ = ["COLUMNS", "cell_figures", "summarise_rows", "format_markdown", "format_csv", "write_table"]

#: (key, header, format) of the table's columns.
COLUMNS = (("psnr", "PSNR dB", ".2f"), ("ssim", "SSIM", ".3f"), ("ate", "ATE mm", ".3f"),
           ("rpe", "RPE mm", ".3f"), ("rpe_deg", "RPE deg", ".3f"), ("s_frame", "s/frame", ".3f"))


def _num(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) else None


def cell_figures(metrics: dict[str, Any]) -> dict[str, float | None]:
    """The table's figures of one finished cell from its parsed ``metrics.json`` (None where absent)."""
    ev = metrics.get("eval") if isinstance(metrics.get("eval"), dict) else {}
    im = ev.get("images") if isinstance(ev.get("images"), dict) else {}
    tr = ev.get("trajectory") if isinstance(ev.get("trajectory"), dict) else {}
    summ = metrics.get("summary") if isinstance(metrics.get("summary"), dict) else {}
    sec = summ.get("seconds_median") if isinstance(summ.get("seconds_median"), dict) else {}
    psnr = _num(im.get("psnr_mean_db"))
    return {"psnr": psnr if psnr is not None else _num(summ.get("psnr_mean")), "ssim": _num(im.get("ssim_mean")),
            "ate": _num(tr.get("ate_rmse_mm")), "rpe": _num(tr.get("rpe_trans_rmse_mm")),
            "rpe_deg": _num(tr.get("rpe_rot_rmse_deg")), "s_frame": _num(sec.get("total"))}


def _stat(values: list[float | None]) -> dict[str, Any]:
    v = np.asarray([x for x in values if x is not None], float)
    if not v.size:
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(v.size)}


def summarise_rows(cells: list["Cell"], figures: dict[str, dict[str, float | None]],
                   failed: dict[str, str]) -> list[dict[str, Any]]:
    """One row per (sequence, setting), in manifest order: each column's median / min / max over the seeds."""
    rows: dict[tuple[str, str], dict[str, Any]] = {}
    for c in cells:
        row = rows.setdefault((c.sequence, c.setting), {"sequence": c.sequence, "setting": c.setting,
                                                        "seeds": [], "done": 0, "failed": 0, "_v": {}})
        row["seeds"].append(c.seed)
        if c.key in figures:
            row["done"] += 1
            for k, _, _ in COLUMNS:
                row["_v"].setdefault(k, []).append(figures[c.key].get(k))
        elif c.key in failed:
            row["failed"] += 1
    out = []
    for row in rows.values():
        vals = row.pop("_v")
        row.update({k: _stat(vals.get(k, [])) for k, _, _ in COLUMNS})
        out.append(row)
    return out


def _cell_text(s: dict[str, Any], fmt: str) -> str:
    if s["median"] is None:
        return "–"
    if s["min"] == s["max"]:
        return f"{s['median']:{fmt}}"
    return f"{s['median']:{fmt}} [{s['min']:{fmt}}–{s['max']:{fmt}}]"


def format_markdown(rows: list[dict[str, Any]], failed: dict[str, str], header: str = "",
                    reports: dict[str, str] | None = None) -> str:
    """The table (median [min–max] over seeds), the list of failed cells and the links to the cells' reports.

    ``reports``: cell key -> its ``report.html`` relative to the results' folder (``t2m report``).
    """
    lines = [header, ""] if header else []
    lines += ["| sequence | setting | seeds done | " + " | ".join(h for _, h, _ in COLUMNS) + " |",
              "|---|---|---|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append(f"| {r['sequence']} | {r['setting']} | {r['done']}/{len(r['seeds'])} | "
                     + " | ".join(_cell_text(r[k], fmt) for k, _, fmt in COLUMNS) + " |")
    if failed:
        lines += ["", f"Failed cells ({len(failed)}):", ""]
        lines += [f"- `{k}`: {msg}" for k, msg in failed.items()]
    if reports:
        lines += ["", f"Reports ({len(reports)}, one page per cell):", ""]
        lines += [f"- [`{k}`]({path})" for k, path in reports.items()]
    return "\n".join(lines) + "\n"


def format_csv(rows: list[dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["sequence", "setting", "seeds", "done", "failed"]
               + [f"{k}_{s}" for k, _, _ in COLUMNS for s in ("median", "min", "max", "n")])
    for r in rows:
        w.writerow([r["sequence"], r["setting"], " ".join(map(str, r["seeds"])), r["done"], r["failed"]]
                   + ["" if r[k][s] is None else repr(r[k][s]) for k, _, _ in COLUMNS
                      for s in ("median", "min", "max", "n")])
    return buf.getvalue()


def collect_figures(cells: list["Cell"], out: Path, done: dict[str, Any]) -> dict[str, dict[str, float | None]]:
    """The figures of every finished cell, read back from its workspace."""
    from t2m.errors import InputError
    from t2m.io.metrics import read_metrics

    figures = {}
    for c in cells:
        if c.key in done:
            try:
                figures[c.key] = cell_figures(read_metrics(c.workspace(out)))
            except InputError:  # a done cell whose metrics vanished since: not in the table
                continue
    return figures


def write_table(manifest: "Manifest", cells: list["Cell"], out: Path, result: "BatchResult") -> list[Path]:
    """Write ``out/results.{md,csv,json}`` for the cells finished so far; returns the paths."""
    from t2m.io.batch import write_results
    from t2m.io.metrics import strict_json

    figures = collect_figures(cells, out, result.done)
    rows = summarise_rows(cells, figures, result.failed)
    reports = {c.key: (c.workspace(out) / "report.html").relative_to(out).as_posix() for c in cells
               if c.key in figures and (c.workspace(out) / "report.html").is_file()}
    state = "interrupted" if result.interrupted else "finished"
    header = (f"# t2m batch: {manifest.source}\n\n{len(figures)} of {len(cells)} cells done, "
              f"{len(result.failed)} failed ({state} {time.strftime('%Y-%m-%d %H:%M:%S')}). "
              "Cells: median over seeds [min–max].")
    record = {"manifest": manifest.source, "out": str(out), "state": state, "seconds": result.seconds,
              "columns": {k: h for k, h, _ in COLUMNS}, "rows": rows,
              "cells": [{"key": c.key, "sequence": c.sequence, "setting": c.setting, "seed": c.seed,
                         "state": ("done" if c.key in figures else "failed" if c.key in result.failed else "pending"),
                         "figures": figures.get(c.key), "error": result.failed.get(c.key),
                         "run": result.done.get(c.key), "report": reports.get(c.key)} for c in cells]}
    result.table = format_markdown(rows, result.failed, header, reports)
    return write_results(out, result.table, format_csv(rows), strict_json(record))
