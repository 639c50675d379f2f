"""Live view of ``t2m run`` in Rerun (``t2m run --rerun [FILE.rrd | spawn]``; ``pip install 't2m[viz]'``).

:class:`RerunLogger` is an observer of :meth:`t2m.pipeline.Pipeline.run`: its
:meth:`~RerunLogger.on_frame` is the run's ``on_frame`` callback and reads what the
pipeline holds after each frame; nothing in the loop changes. Per processed frame
(timeline ``frame``, the frame index) it logs, in the rectified left camera's world:

- ``world/camera``: the camera pose (``Transform3D``, camera-to-world) and its
  pinhole (``Pinhole``: K, image size), with, under it,
  ``world/camera/image`` (the rectified input), ``world/camera/render`` (the map's
  render), ``world/camera/depth`` (the rendered depth, ``DepthImage`` in metres) and
  ``world/camera/tracks`` (the live tracks' pixels, ``Points2D``, class = confident);
- ``world/trajectory``: the camera centres so far (``LineStrips3D``);
- ``world/gaussians``: the Gaussians as ellipsoids (``Ellipsoids3D``: centres, 1-sigma half
  sizes, rotations, colours; the current deformed state, every ``every_gaussians``-th frame);
- ``gate/sigma_theta`` and ``gate/open`` (``Scalars``): the motion gate's statistic and g_t.

Images are logged only for frames that went to the mapper (all of them by default).
A ``.rrd`` file is written as the run goes (``rerun FILE.rrd`` opens it; also
:func:`read_recording`); ``spawn`` starts the native viewer, and where it cannot (no display,
no viewer binary, the spawn fails) the run records into ``WS/rerun.rrd`` instead, with one
warning; ``serve`` serves the web viewer from this process (gRPC and the viewer's page on
localhost; the address is printed), for a machine reached over SSH. Written against
rerun-sdk 0.41 (``RecordingStream.set_time``, ``Scalars``, ``serve_grpc``, ``rerun.chunk.RrdReader``).
"""

from __future__ import annotations

import logging
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import check_output_file

__all__ = ["RerunLogger", "rerun_available", "read_recording", "check_target", "display_available",
           "gaussian_ellipsoids", "APP_ID", "FALLBACK_RECORDING"]

log = logging.getLogger(__name__)

#: Rerun application id of t2m's recordings.
APP_ID = "t2m"
#: Where ``--rerun spawn`` records when no viewer can be started (in the workspace).
FALLBACK_RECORDING = "rerun.rrd"
#: ``--rerun`` targets that are not a file.
LIVE_TARGETS = ("spawn", "serve")


def rerun_available() -> bool:
    """Whether ``rerun-sdk`` can be imported."""
    try:
        import rerun  # noqa: F401
    except ImportError:
        return False
    return True


def _import_rerun() -> Any:
    try:
        import rerun as rr
    except ImportError:
        raise InputError("--rerun: rerun-sdk is not installed (pip install 't2m[viz]' or pip install rerun-sdk)"
                         ) from None
    return rr


def check_target(target: str | Path) -> Any:
    """The rerun module, after checking ``--rerun``'s value (``spawn`` or a ``.rrd`` path); InputError otherwise."""
    rr = _import_rerun()
    if str(target) in LIVE_TARGETS:  # spawn without a viewer to start records into WS/rerun.rrd (_spawn)
        return rr
    if Path(target).suffix != ".rrd":
        raise InputError(f"--rerun {target}: expected a .rrd file, 'spawn' or 'serve'")
    check_output_file(target, "--rerun")
    return rr


def display_available() -> bool:
    """Whether a native viewer window can open here (Linux: an X11 or Wayland display; elsewhere: assumed)."""
    if not sys.platform.startswith("linux"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


class RerunLogger:
    """Log a :class:`~t2m.pipeline.Pipeline` to Rerun after every frame (see the module docstring).

    Args:
        pipeline: the pipeline, before :meth:`~t2m.pipeline.Pipeline.run`.
        target: a ``.rrd`` path to write, ``"spawn"`` (start a viewer; ``WS/rerun.rrd`` when none can
            start) or ``"serve"`` (the web viewer).
        every_gaussians: log the Gaussians every this many frames (they cost the most).
    """

    def __init__(self, pipeline: Any, target: str | Path, every_gaussians: int = 1):
        rr = check_target(target)
        self.rr, self.pipe = rr, pipeline
        self.every_gaussians = max(1, int(every_gaussians))
        self.rec = rr.RecordingStream(APP_ID)
        self.target = str(target)
        if self.target == "spawn":
            self._spawn()
        elif self.target == "serve":
            url = self.rec.serve_grpc()
            rr.serve_web_viewer(connect_to=url, open_browser=False)
            print(f"t2m run: Rerun web viewer on http://localhost:9090/?url={url} (open it in a browser; the "
                  "viewer stops with the run)")
        else:
            self._save(Path(target))
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)  # the camera's x right, y down, z forward
        self._centres: list[np.ndarray] = []
        self._n = 0

    def _save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.rec.save(str(path))
        self.path = path

    def _spawn(self) -> None:
        """The native viewer, or ``WS/rerun.rrd`` with one warning where it cannot start."""
        fallback = Path(self.pipe.ws.root) / FALLBACK_RECORDING
        import shutil

        why = None if display_available() else "no display (DISPLAY / WAYLAND_DISPLAY unset)"
        if why is None and shutil.which("rerun") is None:  # what rr.spawn() starts
            why = "no Rerun viewer (`rerun`) on PATH"
        if why is None:
            try:
                self.rec.spawn()
                self.path = None
                return
            except Exception as exc:  # the viewer binary missing, or it failed to start: rerun's own errors
                why = f"{exc.__class__.__name__}: {str(exc).strip().splitlines()[0] if str(exc).strip() else ''}"
        log.warning("--rerun: cannot start the Rerun viewer (%s); recording into %s instead (open it with "
                    "`rerun %s`, or pass --rerun serve for the web viewer)", why, fallback, fallback)
        self.target = str(fallback)
        self._save(fallback)

    def on_frame(self, record: Any) -> None:
        """The ``on_frame`` callback of :meth:`Pipeline.run <t2m.pipeline.Pipeline.run>`."""
        rr, p, t = self.rr, self.pipe, int(record.frame)
        self.rec.set_time("frame", sequence=t)
        T = p.refined.get(t, p.odometry_poses.get(t))
        if T is not None:
            self._centres.append(np.asarray(T[:3, 3], np.float32))
            self.rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            w, h = p.rect.size
            self.rec.log("world/camera", rr.Pinhole(image_from_camera=p.rect.K, resolution=[w, h]))
            self.rec.log("world/trajectory", rr.LineStrips3D([np.stack(self._centres)]))
        self._log_images(t)
        gate = 0.0 if np.isnan(record.sigma_theta) else float(record.sigma_theta)
        self.rec.log("gate/sigma_theta", rr.Scalars(gate))
        self.rec.log("gate/open", rr.Scalars(float(record.gate)))
        if self._n % self.every_gaussians == 0 and len(p.mapper.gaussians):
            self.rec.log("world/gaussians", gaussian_ellipsoids(rr, p.mapper.gaussian_arrays()))
        self._n += 1

    def _log_images(self, t: int) -> None:
        from t2m.imageops import to_uint8

        rr, p = self.rr, self.pipe
        last = getattr(p.stage, "last", None)
        if last is None or last[0] != t:
            return  # not mapped (keyframe selection): no input or render to show
        _, frame, m = last
        self.rec.log("world/camera/image", rr.Image(to_uint8(frame.left)))
        if m.render is not None:
            self.rec.log("world/camera/render", rr.Image(to_uint8(m.render)))
        if m.render_depth is not None:
            self.rec.log("world/camera/depth", rr.DepthImage(m.render_depth, meter=1.0))
        _, uv, conf = p.odo.tracker.live()
        if len(uv):
            self.rec.log("world/camera/tracks", rr.Points2D(np.asarray(uv, np.float32), radii=1.5))

    def close(self) -> None:
        """Flush the recording (the .rrd is complete after this); a viewer that went away is a warning."""
        try:
            self.rec.flush()
            if self.target not in LIVE_TARGETS:
                self.rec.disconnect()
        except Exception as exc:  # a spawned viewer closed, a lost connection: the run's outputs stand
            log.warning("--rerun: the recording could not be flushed (%s: %s); the run's outputs are complete",
                        exc.__class__.__name__, exc)


def gaussian_ellipsoids(rr: Any, g: dict[str, np.ndarray]) -> Any:
    """``Mapper.gaussian_arrays()`` as ``rr.Ellipsoids3D``: 1-sigma half sizes, xyzw rotations, colours, opacity."""
    from t2m.imageops import sh_to_rgb

    q = np.asarray(g["quats_wxyz"], np.float64)
    q = q / np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
    alpha = 1.0 / (1.0 + np.exp(-np.asarray(g["opacity_logits"], np.float64).reshape(-1, 1)))
    rgba = np.concatenate([np.clip(sh_to_rgb(g["f_dc"]), 0, 1), alpha], axis=1)
    return rr.Ellipsoids3D(centers=g["means"], half_sizes=np.exp(g["log_scales"]), quaternions=q[:, [1, 2, 3, 0]],
                           colors=(rgba * 255).round().astype(np.uint8), fill_mode="solid")


def read_recording(path: str | Path) -> dict[str, dict[str, Any]]:
    """What a ``.rrd`` file holds, per entity: the frames logged and the components' values.

    Returns ``{entity path: {"frames": sorted frame indices, "components": {name: [values per row]}}}``
    (static entities have no frames).

    Raises:
        InputError: rerun-sdk is missing, or the file is not a recording.
    """
    _import_rerun()
    from rerun.chunk import RrdReader

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such recording")
    try:
        chunks = RrdReader(path).stream().to_chunks()
    except Exception as exc:  # rerun raises its own error types
        raise InputError(f"{path}: not a Rerun recording ({exc.__class__.__name__})") from None
    out: dict[str, dict[str, Any]] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        entry = out.setdefault(str(chunk.entity_path), {"frames": [], "components": {}})
        names = batch.schema.names
        if "frame" in names:
            entry["frames"] += [int(v) for v in batch.column("frame").to_pylist() if v is not None]
        for name in names:
            if ":" in name:
                entry["components"].setdefault(name, []).extend(batch.column(name).to_pylist())
    for entry in out.values():
        entry["frames"] = sorted(set(entry["frames"]))
    return out
