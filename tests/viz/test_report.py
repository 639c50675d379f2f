"""`t2m report`: the page of a run, its figures, its notes on what is missing, and bad input."""

from __future__ import annotations

import re
import shutil

import numpy as np

from t2m.cli.main import main
from t2m.viz.report import FIGURES, RunData, collect_run, warnings, write_report


def test_report_has_every_figure_and_needs_no_network(run_ws, tmp_path, capsys):
    out = tmp_path / "page" / "r.html"
    assert main(["report", str(run_ws), "--out", str(out), "-q"]) == 0
    assert f"{out} (" in capsys.readouterr().out
    page = out.read_text(encoding="utf-8")
    for name in FIGURES:
        m = re.search(rf'<figure id="fig-{name}" data-figure="{name}"( class="missing")?>', page)
        assert m and not m.group(1), name  # drawn, not a note
    # self-contained: every src / href is inline data or a fragment, nothing to fetch
    refs = re.findall(r'(?:src|href)="([^"]*)"', page)
    assert refs and all(r.startswith(("data:image/png;base64,", "data:image/jpeg;base64,", "#")) for r in refs)
    assert "<script" not in page and "@import" not in page and "url(" not in page
    # the run's command and its configuration
    assert f"t2m run {run_ws.parent / 'seq'} --out {run_ws}" in page
    assert "max_gaussians: 4000" in page
    # ATE of the refined trajectory against the sequence's groundtruth.txt, found through rectification.json
    assert "ATE RMSE, refined, SE(3)-aligned [mm]" in page


def test_summary_figures_match_the_workspace(run_ws):
    import json

    data = collect_run(run_ws)
    m = json.loads((run_ws / "metrics.json").read_text())
    assert len(data.records) == len(m["frames"]) == 12
    assert data.gt is not None and data.T_w_c.shape == (12, 4, 4)
    assert sorted(data.sharpness) == list(range(12)) and all(0.2 < s < 2 for s in data.sharpness.values())
    assert data.depth["n"] == 12 and data.depth["reference"].startswith("ground truth")
    assert [g for _, _, g in data.gate_rows] == [int(f["gate"]) for f in m["frames"][1:]]


def test_missing_parts_become_notes_and_the_page_is_still_written(run_ws, tmp_path):
    ws = tmp_path / "ws"
    shutil.copytree(run_ws, ws)
    for name in ("renders", "posegraph.g2o", "rectification.json", "gate.csv"):
        p = ws / name
        shutil.rmtree(p) if p.is_dir() else p.unlink()
    done = write_report(ws)
    assert done["figures"] == {"trajectory": True, "ate": False, "image": True, "gate": False, "strips": False,
                               "posegraph": False, "timings": True}
    page = (ws / "report.html").read_text(encoding="utf-8")
    assert "posegraph.g2o not found" in page and "no renders in" in page and "gate.csv not found" in page
    assert any("no ground truth" in w for w in done["warnings"])


def test_warnings_list_held_frames_the_gaussian_cap_and_failed_alignments(run_ws):
    data = collect_run(run_ws)
    data.records = [{"frame": 0, "status": "first/first", "n_gaussians": 100},
                    {"frame": 1, "status": "held_no_tracks/mapped", "n_gaussians": 3999},
                    {"frame": 2, "status": "held_degenerate/mapped", "n_gaussians": 4000},
                    {"frame": 3, "status": "held_no_tracks/mapped", "n_gaussians": 4000}]
    data.log_lines = [("t", "W", "t2m.frontend.odometry", "frame 2: alignment failed (too few inliers); pose held")]
    w = warnings(data)
    assert "2 frame(s) held no tracks: 1, 3" in w and "1 frame(s) held degenerate: 2" in w
    assert data.size == (128, 96)  # below 320x256: the budget is mapping.max_gaussians itself
    assert any(s.startswith("Gaussian cap reached: the budget of 4000 ") and "at frame 2;" in s for s in w)
    assert any(s.startswith("1 failed alignment(s)") for s in w)
    assert not warnings(RunData(ws=run_ws, config=data.config))


def test_bad_workspace_is_one_line_exit_2(tmp_path, capsys):
    assert main(["report", str(tmp_path / "nope")]) == 2
    assert capsys.readouterr().err.strip().endswith("workspace not found: run `t2m run DATA --out "
                                                    f"{tmp_path / 'nope'}` first")
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "metrics.json: not found" in err[0]
    assert not (tmp_path / "empty" / "report.html").exists()


def test_strip_frames_are_the_best_and_the_worst(run_ws):
    from t2m.viz.report import _strip_frames

    data = collect_run(run_ws)
    psnr = {r["frame"]: r["psnr"] for r in data.records}
    best_first = sorted(psnr, key=lambda f: -psnr[f])
    assert _strip_frames(data) == best_first[:2] + best_first[::-1][:2]
    assert np.isfinite(list(psnr.values())).all()
