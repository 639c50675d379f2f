"""Builders of tiny sequences and calibration files for the io tests (exposed as the ``kit`` fixture)."""

from __future__ import annotations

import struct
import types
from pathlib import Path

import cv2
import numpy as np
import pytest

# A StereoMIS-like rig at 32x24 px: distorted, slightly rotated, baseline 5.2 mm.
INI_VALUES = {
    "StereoLeft": {
        "res_x": "32", "res_y": "24", "fc_x": "40.5", "fc_y": "41.25", "cc_x": "15.75", "cc_y": "11.5",
        "kc_0": "-0.1", "kc_1": "0.02", "kc_2": "0.001", "kc_3": "-0.002", "kc_4": "0.003",
        "kc_5": "0", "kc_6": "0", "kc_7": "0",
    },
    "StereoRight": {
        "res_x": "32", "res_y": "24", "fc_x": "40.0", "fc_y": "40.75", "cc_x": "16.25", "cc_y": "12.0",
        "kc_0": "-0.09", "kc_1": "0.01", "kc_2": "0", "kc_3": "0", "kc_4": "0",
        "kc_5": "0.004", "kc_6": "0", "kc_7": "0",
    },
}


def rotation_about_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


INI_R = rotation_about_y(0.01)
INI_T_MM = np.array([-5.2, 0.05, -0.1])


def ini_text(values=None, R=INI_R, T_mm=INI_T_MM, drop=(), override=None) -> str:
    """A StereoCalibration.ini as a string; ``drop`` = (section, key) pairs or section names to leave out."""
    values = {s: dict(v) for s, v in (values or INI_VALUES).items()}
    values["StereoRight"].update({f"R_{i}": repr(float(v)) for i, v in enumerate(np.asarray(R).reshape(-1))})
    values["StereoRight"].update({f"T_{i}": repr(float(v)) for i, v in enumerate(T_mm)})
    for (sec, key), val in (override or {}).items():
        values[sec][key] = val
    lines = []
    for sec, kv in values.items():
        if sec in drop:
            continue
        lines.append(f"[{sec}]")
        lines += [f"{k} = {v}" for k, v in kv.items() if (sec, k) not in drop]
        lines.append("")
    return "\n".join(lines)


def write_ini(path: Path, **kw) -> Path:
    path.write_text(ini_text(**kw))
    return path


def write_ideal_ini(folder: Path, w: int, h: int, fx: float = 30.0, baseline_mm: float = 5.0) -> Path:
    """An undistorted rectified rig for a w x h sequence."""
    vals = {
        s: {"res_x": str(w), "res_y": str(h), "fc_x": str(fx), "fc_y": str(fx), "cc_x": str((w - 1) / 2),
            "cc_y": str((h - 1) / 2), **{f"kc_{i}": "0" for i in range(8)}}
        for s in ("StereoLeft", "StereoRight")
    }
    return write_ini(folder / "StereoCalibration.ini", values=vals, R=np.eye(3), T_mm=np.array([-baseline_mm, 0, 0]))


def frame_colour(i: int) -> tuple[np.ndarray, np.ndarray]:
    """RGB uint8 colours of the left and right view of frame i (distinct, far apart)."""
    left = np.array([255, 0, 0], np.uint8) if i % 2 == 0 else np.array([0, 255, 0], np.uint8)
    right = np.array([0, 0, 255], np.uint8)
    return left, right


def write_png_rgb(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    assert cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def make_frames_seq(root: Path, n: int = 4, w: int = 32, h: int = 24, masks: bool = False, gt: bool = False) -> Path:
    """A StereoMIS PNG sequence: video_frames/NNNNNN{l,r}.png, ini, optional masks and groundtruth."""
    root.mkdir(parents=True, exist_ok=True)
    write_ideal_ini(root, w, h)
    for i in range(n):
        cl, cr = frame_colour(i)
        write_png_rgb(root / "video_frames" / f"{i:06d}l.png", np.broadcast_to(cl, (h, w, 3)).copy())
        write_png_rgb(root / "video_frames" / f"{i:06d}r.png", np.broadcast_to(cr, (h, w, 3)).copy())
        if masks:
            m = np.zeros((h, w), np.uint8)
            m[:, : w // 2 + i] = 255  # tissue on the left part, growing with i
            (root / "masks").mkdir(exist_ok=True)
            assert cv2.imwrite(str(root / "masks" / f"{i:06d}l.png"), m)
    if gt:
        write_groundtruth(root / "groundtruth.txt", n)
    return root


def gt_poses(n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        T[i, :3, :3] = rotation_about_y(0.05 * i)
        T[i, :3, 3] = [0.001 * i, -0.002 * i, 0.0005 * i * i]
    return T


def write_groundtruth(path: Path, n: int) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = gt_poses(n)
    q = Rotation.from_matrix(T[:, :3, :3]).as_quat()
    path.write_text("".join(f"{i} {' '.join(repr(float(v)) for v in (*T[i, :3, 3], *q[i]))}\n" for i in range(n)))
    return T


def make_video_seq(root: Path, n: int = 5, w: int = 32, h: int = 24, fourcc: str = "mp4v", ext: str = ".mp4") -> Path:
    """A stacked stereo video root/<root.name><ext> (left on top) and its ini."""
    root.mkdir(parents=True, exist_ok=True)
    write_ideal_ini(root, w, h)
    vw = cv2.VideoWriter(str(root / f"{root.name}{ext}"), cv2.VideoWriter_fourcc(*fourcc), 10, (w, 2 * h))
    assert vw.isOpened()
    for i in range(n):
        cl, cr = frame_colour(i)
        img = np.concatenate([np.broadcast_to(cl, (h, w, 3)), np.broadcast_to(cr, (h, w, 3))], axis=0)
        vw.write(np.ascontiguousarray(cv2.cvtColor(img, cv2.COLOR_RGB2BGR)))
    vw.release()
    return root


def _chunk(fourcc: bytes, data: bytes) -> bytes:
    return fourcc + struct.pack("<I", len(data)) + data + (b"\0" if len(data) % 2 else b"")


def _list(kind: bytes, payload: bytes) -> bytes:
    return b"LIST" + struct.pack("<I", len(payload) + 4) + kind + payload


def write_mjpeg_avi(path: Path, frames_bgr: list[np.ndarray], fps: int = 10) -> None:
    """A minimal MJPEG AVI written by hand: cv2.VideoWriter rounds odd sizes down, this does not."""
    h, w = frames_bgr[0].shape[:2]
    jpgs = [cv2.imencode(".jpg", f)[1].tobytes() for f in frames_bgr]
    n = len(jpgs)
    avih = struct.pack("<14I", 1_000_000 // fps, 0, 0, 0x10, n, 0, 1, 0, w, h, 0, 0, 0, 0)
    strh = struct.pack("<4s4sIHHIIIIIIIIhhhh", b"vids", b"MJPG", 0, 0, 0, 0, 1, fps, 0, n, 0, 0xFFFFFFFF, 0, 0, 0, w, h)
    strf = struct.pack("<IiiHH4sIiiII", 40, w, h, 1, 24, b"MJPG", w * h * 3, 0, 0, 0, 0)
    hdrl = _list(b"hdrl", _chunk(b"avih", avih) + _list(b"strl", _chunk(b"strh", strh) + _chunk(b"strf", strf)))
    movi, idx, off = b"", b"", 4
    for j in jpgs:
        c = _chunk(b"00dc", j)
        idx += struct.pack("<4sIII", b"00dc", 0x10, off, len(j))
        movi += c
        off += len(c)
    body = b"AVI " + hdrl + _list(b"movi", movi) + _chunk(b"idx1", idx)
    path.write_bytes(b"RIFF" + struct.pack("<I", len(body)) + body)


@pytest.fixture
def kit():
    """The builders above, as attributes."""
    mine = {k: v for k, v in globals().items() if callable(v) and getattr(v, "__module__", None) == __name__}
    return types.SimpleNamespace(**mine, INI_VALUES=INI_VALUES, INI_R=INI_R, INI_T_MM=INI_T_MM)
