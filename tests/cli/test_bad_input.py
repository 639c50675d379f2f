"""`t2m info` on bad sequences: one line `t2m: error: <file>: <problem>`, exit 2, no traceback."""

from __future__ import annotations

import json
import re
import struct
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from t2m.cli import main as cli_main

W, H = 16, 12


def ini(w: int = W, h: int = H, drop_key: str | None = None, fc_x: str = "20.0") -> str:
    lines = []
    for sec in ("StereoLeft", "StereoRight"):
        kv = {"res_x": w, "res_y": h, "fc_x": fc_x, "fc_y": 20.0, "cc_x": (w - 1) / 2, "cc_y": (h - 1) / 2}
        kv.update({f"kc_{i}": 0 for i in range(8)})
        if sec == "StereoRight":
            kv.update({f"R_{i}": float(i in (0, 4, 8)) for i in range(9)})
            kv.update({"T_0": -5.0, "T_1": 0.0, "T_2": 0.0})
        lines.append(f"[{sec}]")
        lines += [f"{k} = {v}" for k, v in kv.items() if not (sec == "StereoRight" and k == drop_key)]
    return "\n".join(lines) + "\n"


def png_seq(root: Path, n: int = 3, masks: bool = False) -> Path:
    (root / "video_frames").mkdir(parents=True)
    (root / "StereoCalibration.ini").write_text(ini())
    for i in range(n):
        for side, colour in (("l", (0, 0, 255)), ("r", (255, 0, 0))):
            cv2.imwrite(str(root / "video_frames" / f"{i:06d}{side}.png"), np.full((H, W, 3), colour, np.uint8))
        if masks:
            (root / "masks").mkdir(exist_ok=True)
            cv2.imwrite(str(root / "masks" / f"{i:06d}l.png"), np.full((H, W), 255, np.uint8))
    return root


def odd_height_avi(path: Path, w: int, h: int, n: int = 2) -> None:
    """A hand-made MJPEG AVI (cv2.VideoWriter rounds an odd height down)."""

    def chunk(cc: bytes, data: bytes) -> bytes:
        return cc + struct.pack("<I", len(data)) + data + (b"\0" if len(data) % 2 else b"")

    def lst(kind: bytes, payload: bytes) -> bytes:
        return b"LIST" + struct.pack("<I", len(payload) + 4) + kind + payload

    jpg = cv2.imencode(".jpg", np.zeros((h, w, 3), np.uint8))[1].tobytes()
    avih = struct.pack("<14I", 100_000, 0, 0, 0x10, n, 0, 1, 0, w, h, 0, 0, 0, 0)
    strh = struct.pack("<4s4sIHHIIIIIIIIhhhh", b"vids", b"MJPG", 0, 0, 0, 0, 1, 10, 0, n, 0, 0xFFFFFFFF, 0, 0, 0, w, h)
    strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
    hdrl = lst(b"hdrl", chunk(b"avih", avih) + lst(b"strl", chunk(b"strh", strh) + chunk(b"strf", strf)))
    c = chunk(b"00dc", jpg)
    idx = b"".join(struct.pack("<4sIII", b"00dc", 0x10, 4 + k * len(c), len(jpg)) for k in range(n))
    body = b"AVI " + hdrl + lst(b"movi", c * n) + chunk(b"idx1", idx)
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)


def run_info(capsys, path: Path) -> tuple[int, list[str]]:
    rc = cli_main.main(["info", str(path)])
    err = capsys.readouterr().err.strip().splitlines()
    return rc, err


def assert_one_error(rc: int, err: list[str], *fragments: str) -> None:
    assert rc == 2
    errors = [ln for ln in err if ln.startswith("t2m: error:")]
    assert len(errors) == 1, err
    for frag in fragments:
        assert frag in errors[0], errors[0]


def test_info_prints_a_table_and_json(tmp_path: Path, capsys):
    seq = png_seq(tmp_path / "seq", n=3, masks=True)
    (seq / "groundtruth.txt").write_text("".join(f"{i} 0 0 {0.001 * i} 0 0 0 1\n" for i in range(3)))
    assert cli_main.main(["info", str(seq)]) == 0
    out = capsys.readouterr().out
    rows = dict(re.split(r"\s{2,}", ln.strip(), maxsplit=1) for ln in out.strip().splitlines())
    assert rows["layout"] == "stereomis-frames" and rows["frames"] == "3" and rows["frame size"] == "16 x 12 px"
    assert rows["fx, fy"] == "20.00, 20.00 px" and rows["cx, cy"] == "7.50, 5.50 px"
    assert rows["baseline"] == "5.000 mm" and rows["f*B"] == "0.1000 px*m" and rows["distortion"] == "no"
    assert rows["rectified"].startswith("looks rectified") and rows["poses"] == "yes (3)" and rows["masks"] == "yes"
    assert cli_main.main(["info", str(seq), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 3 and (info["width"], info["height"]) == (W, H) and info["masks"] is True
    assert info["poses"] == 3 and info["calibration"]["baseline_mm"] == pytest.approx(5.0)
    assert info["calibration"]["fB_px_m"] == pytest.approx(0.1) and info["calibration"]["distortion"] is False


def test_missing_calibration(tmp_path: Path, capsys):
    seq = png_seq(tmp_path / "seq")
    (seq / "StereoCalibration.ini").unlink()
    assert_one_error(*run_info(capsys, seq), str(seq), "no calibration file found")


@pytest.mark.parametrize(
    "text, fragment",
    [(ini(drop_key="T_2"), "[StereoRight] is missing key T_2"), (ini(fc_x="abc"), "fc_x is not a number: 'abc'")],
)
def test_malformed_calibration(tmp_path: Path, capsys, text, fragment):
    seq = png_seq(tmp_path / "seq")
    (seq / "StereoCalibration.ini").write_text(text)
    assert_one_error(*run_info(capsys, seq), str(seq / "StereoCalibration.ini"), fragment)


def test_odd_height_video(tmp_path: Path, capsys):
    seq = tmp_path / "vid"
    seq.mkdir()
    (seq / "StereoCalibration.ini").write_text(ini(W, H))
    odd_height_avi(seq / "vid.avi", W, 2 * H + 1)
    assert_one_error(*run_info(capsys, seq), str(seq / "vid.avi"), f"frame height {2 * H + 1} is odd")


def test_left_right_counts_differ(tmp_path: Path, capsys):
    seq = png_seq(tmp_path / "seq", n=3)
    (seq / "video_frames" / "000002r.png").unlink()
    assert_one_error(*run_info(capsys, seq), str(seq / "video_frames" / "000002l.png"), "no right partner",
                     "3 left and 2 right")


def test_masks_missing_for_some_frames(tmp_path: Path, capsys):
    seq = png_seq(tmp_path / "seq", n=4, masks=True)
    for i in (1, 3):
        (seq / "masks" / f"{i:06d}l.png").unlink()
    assert_one_error(*run_info(capsys, seq), str(seq / "masks" / "000001l.png"), "mask missing", "2 of 4 frames")


def test_pose_file_with_wrong_column_count(tmp_path: Path, capsys):
    seq = png_seq(tmp_path / "seq", n=3)
    (seq / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    assert_one_error(*run_info(capsys, seq), str(seq / "groundtruth.txt"), "line 3: expected 8 columns", "got 7")


def test_subprocess_prints_exactly_one_error_line(tmp_path: Path):
    seq = png_seq(tmp_path / "seq", n=3)
    (seq / "groundtruth.txt").write_text("0 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 1\n")
    out = subprocess.run([sys.executable, "-m", "t2m.cli.main", "info", str(seq)], capture_output=True, text=True)
    assert out.returncode == 2, out.stderr
    assert "Traceback" not in out.stderr
    lines = [ln for ln in out.stderr.splitlines() if ln.strip()]
    assert len([ln for ln in lines if ln.startswith("t2m: error:")]) == 1, out.stderr
    assert lines[-1] == (
        f"t2m: error: {seq / 'groundtruth.txt'}: line 3: "
        "expected 8 columns (timestamp tx ty tz qx qy qz qw), got 7"
    )


def avi_with_a_corrupt_frame(path: Path, w: int, h: int, n: int, bad: int) -> None:
    """An MJPEG AVI whose frame ``bad`` is not a JPEG (a file damaged in the middle)."""

    def chunk(cc: bytes, data: bytes) -> bytes:
        return cc + struct.pack("<I", len(data)) + data + (b"\0" if len(data) % 2 else b"")

    def lst(kind: bytes, payload: bytes) -> bytes:
        return b"LIST" + struct.pack("<I", len(payload) + 4) + kind + payload

    jpg = cv2.imencode(".jpg", np.full((h, w, 3), 128, np.uint8))[1].tobytes()
    frames = [jpg if k != bad else b"\xff\xd8" + b"\0" * (len(jpg) - 2) for k in range(n)]
    avih = struct.pack("<14I", 100_000, 0, 0, 0x10, n, 0, 1, 0, w, h, 0, 0, 0, 0)
    strh = struct.pack("<4s4sIHHIIIIIIIIhhhh", b"vids", b"MJPG", 0, 0, 0, 0, 1, 10, 0, n, 0, 0xFFFFFFFF, 0, 0, 0, w, h)
    strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
    hdrl = lst(b"hdrl", chunk(b"avih", avih) + lst(b"strl", chunk(b"strh", strh) + chunk(b"strf", strf)))
    chunks = [chunk(b"00dc", f) for f in frames]
    offsets = np.cumsum([4] + [len(c) for c in chunks[:-1]])
    idx = b"".join(struct.pack("<4sIII", b"00dc", 0x10, int(o), len(f)) for o, f in zip(offsets, frames))
    body = b"AVI " + hdrl + lst(b"movi", b"".join(chunks)) + chunk(b"idx1", idx)
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)


def test_info_checks_every_frame_header(tmp_path: Path, capsys):
    # Issue 16.18: these passed `t2m info` and failed later in a run.
    seq = png_seq(tmp_path / "a", n=3)
    cv2.imwrite(str(seq / "video_frames" / "000000r.png"), np.zeros((H, W + 2, 3), np.uint8))
    assert_one_error(*run_info(capsys, seq), str(seq / "video_frames" / "000000r.png"),
                     f"frame 0's right view is {W + 2}x{H}, expected {W}x{H}")
    seq = png_seq(tmp_path / "b", n=6)
    (seq / "video_frames" / "000004l.png").write_bytes(b"")
    assert_one_error(*run_info(capsys, seq), str(seq / "video_frames" / "000004l.png"), "empty file (0 bytes)")
    seq = png_seq(tmp_path / "c", n=3)
    assert cli_main.main(["info", str(seq)]) == 0
    assert "6 image headers checked" in capsys.readouterr().out  # 3 pairs
    assert cli_main.main(["info", str(seq), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["checked"] == "headers" and info["checked_files"] == 6


def test_info_deep_decodes_a_video_corrupt_in_the_middle(tmp_path: Path, capsys):
    seq = tmp_path / "vid"
    seq.mkdir()
    (seq / "StereoCalibration.ini").write_text(ini(W, H))
    avi_with_a_corrupt_frame(seq / "vid.avi", W, 2 * H, n=6, bad=3)
    assert cli_main.main(["info", str(seq)]) == 0  # first and last frames decode
    capsys.readouterr()
    rc = cli_main.main(["info", str(seq), "--deep"])
    err = capsys.readouterr().err.strip().splitlines()
    assert_one_error(rc, err, str(seq / "vid.avi"), "could not decode frame 3")


def test_info_shows_the_disparity_search_and_refuses_an_unsearchable_one(tmp_path: Path, capsys, monkeypatch):
    seq = png_seq(tmp_path / "seq", n=2)
    assert cli_main.main(["info", str(seq), "--json", "--set", "depth.min_depth=0.01",
                          "--set", "depth.max_depth=0.2"]) == 0
    d = json.loads(capsys.readouterr().out)["disparity"]
    assert d == {"min_px": 0, "max_px": 15, "min_depth": 0.01, "max_depth": 0.2,  # f*B = 20 px * 5 mm = 0.1 px*m
                 "observed_far_px": None, "observed_near_px": None, "warning": None}  # flat frames: nothing seen
    (seq / "StereoCalibration.ini").write_text(ini().replace("T_0 = -5.0", "T_0 = -5000000.0"))  # 5 km
    monkeypatch.delenv("T2M_RIG", raising=False)
    assert_one_error(*run_info(capsys, seq), "baseline 5e+06 mm is outside 0.5..50 mm")  # no endoscope's rig
    monkeypatch.setenv("T2M_RIG", "any")  # taken as another rig: the disparity search is what fails
    # an explicit range the image cannot search, and the auto range of an absurd rig: one error each
    rc = cli_main.main(["info", str(seq), "--set", "depth.min_depth=0.03", "--set", "depth.max_depth=0.2"])
    assert_one_error(rc, capsys.readouterr().err.strip().splitlines(), "beyond the image width (16 px)",
                     "baseline in millimetres")
    assert_one_error(*run_info(capsys, seq), "nearest depth a 16 px wide image can match", "baseline in millimetres")


@pytest.mark.parametrize("stage", ["info", "eval", "perturb"])
def test_info_eval_perturb_load_and_validate_the_config(tmp_path: Path, capsys, stage):
    # Issue 14.6: these accepted --config / --set and ignored them.
    seq = png_seq(tmp_path / "seq", n=3)
    (seq / "groundtruth.txt").write_text("".join(f"{i} 0 0 {0.001 * i} 0 0 0 1\n" for i in range(3)))
    ws = tmp_path / "ws"
    ws.mkdir()
    argv = {"info": ["info", str(seq)], "eval": ["eval", str(ws), "--gt", str(seq)],
            "perturb": ["perturb", str(seq / "groundtruth.txt"), "--out", str(tmp_path / "p.txt")]}[stage]
    cases = ((["--config", str(tmp_path / "nonexistent.yaml")], "nonexistent.yaml: configuration file not found"),
             (["--set", "gate.nosuch=1"], "--set gate.nosuch=1: unknown key (known in gate:"),
             (["--set", "gate.tau=abc"], "--set gate.tau=abc: expected a number, got 'abc'"))
    for extra, fragment in cases:
        rc = cli_main.main(argv + extra)
        err = capsys.readouterr().err.strip().splitlines()
        assert_one_error(rc, err, fragment)
        assert "gate.tau.gate" not in err[-1] and "gate.nosuch.gate" not in err[-1]


def test_perturb_out_under_a_file_names_it(tmp_path: Path, capsys):
    poses = tmp_path / "gt.txt"
    poses.write_text("".join(f"{i} 0 0 {0.001 * i} 0 0 0 1\n" for i in range(3)))
    (tmp_path / "afile").write_text("x")
    rc = cli_main.main(["perturb", str(poses), "--out", str(tmp_path / "afile" / "p.txt")])
    assert_one_error(rc, capsys.readouterr().err.strip().splitlines(), f"{tmp_path / 'afile'} is a file, not a folder")


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["run", "SEQ", "--out", ""], "--out '': empty path"),
        (["odometry", "SEQ", "--out", " "], "--out ' ': empty path"),
        (["info", ""], "DATA '': empty path"),
        (["run", "SEQ", "--out", "WS", "--size", "100000x100000"],
         "--size '100000x100000': width and height must be 16..8192 px"),
        (["run", "SEQ", "--out", "WS", "--size", "12345678901234567890x2"], "expected WIDTHxHEIGHT"),
        (["run", "SEQ", "--out", "WS", "--size", "1x1"], "must be 16..8192 px, got 1x1"),
        (["run", "SEQ", "--out", "WS", "--every", "0"], "--every 0: must be in [1, 1000000], got 0"),
        (["run", "SEQ", "--out", "WS", "--every", "-2"], "--every -2: must be in [1, 1000000], got -2"),
        (["run", "SEQ", "--out", "WS", "--set", "run.checkpoint_every=-1"],
         "--set run.checkpoint_every=-1: must be >= 0"),
    ],
)
def test_run_arguments_are_checked_before_anything_is_written(tmp_path: Path, capsys, monkeypatch, argv, fragment):
    # Issues 16.2, 16.4, 16.12: --out '' wrote into the current folder; huge sizes were OpenCV tracebacks.
    seq = png_seq(tmp_path / "seq", n=3)
    monkeypatch.chdir(tmp_path)
    before = sorted(p.name for p in tmp_path.iterdir())
    rc = cli_main.main([str(seq) if a == "SEQ" else a for a in argv])
    assert_one_error(rc, capsys.readouterr().err.strip().splitlines(), fragment)
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written


def test_run_lists_only_the_outputs_it_wrote(tmp_path: Path, capsys, monkeypatch):
    # Issue 16.17: "wrote ... mesh.ply" when no mesh was written.
    import t2m.pipeline

    class FakePipeline:
        def __init__(self, data, out, cfg, **kw):
            self.ws = type("WS", (), {"root": Path(out)})()

        def run(self, progress=False):
            self.ws.root.mkdir(exist_ok=True)
            for name in ("trajectory.tum", "gaussians.ply", "metrics.json"):
                (self.ws.root / name).write_text("x")
            return {"frames": 3, "seconds_median": {}}

    monkeypatch.setattr(t2m.pipeline, "Pipeline", FakePipeline)
    assert cli_main.main(["run", str(png_seq(tmp_path / "seq")), "--out", str(tmp_path / "ws")]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    assert last == f"t2m run: wrote {tmp_path / 'ws'} (trajectory.tum, gaussians.ply, metrics.json, ...)"


def test_frames_too_narrow_for_stereo_say_so(tmp_path: Path, capsys):
    seq = tmp_path / "seq"
    (seq / "video_frames").mkdir(parents=True)
    (seq / "StereoCalibration.ini").write_text(ini(w=1, h=1))  # 1x1 frames: not a baseline problem
    for i in range(2):
        for side in "lr":
            cv2.imwrite(str(seq / "video_frames" / f"{i:06d}{side}.png"), np.full((1, 1, 3), 128, np.uint8))
    rc = cli_main.main(["odometry", str(seq), "--out", str(tmp_path / "ws"), "-q"])
    assert_one_error(rc, capsys.readouterr().err.strip().splitlines(), "frames are 1 px wide, too narrow")
