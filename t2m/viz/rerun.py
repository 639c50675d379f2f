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
- ``world/gaussians``: the Gaussians' centres and colours (``Points3D``, the current
  deformed state, every ``every_gaussians``-th frame);
- ``gate/sigma_theta`` and ``gate/open`` (``Scalars``): the motion gate's statistic and g_t.

Images are logged only for frames that went to the mapper (all of them by default).
A ``.rrd`` file is written as the run goes (``rerun FILE.rrd`` opens it; also
:func:`read_recording`); ``spawn`` starts the viewer. Written against rerun-sdk 0.41
(``RecordingStream.set_time``, ``Scalars``, ``rerun.chunk.RrdReader``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError
from t2m.io.workspace import check_output_file

__all__ = ["RerunLogger", "rerun_available", "read_recording", "check_target", "APP_ID"]

#: Rerun application id of t2m's recordings.
APP_ID = "t2m"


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
    if str(target) == "spawn":
        import shutil

        if shutil.which("rerun") is None:  # what rr.spawn() runs
            raise InputError("--rerun spawn: no Rerun viewer (`rerun`) on PATH to spawn; install it, put it on "
                             "PATH, or record into a file with --rerun FILE.rrd")
        return rr
    if Path(target).suffix != ".rrd":
        raise InputError(f"--rerun {target}: expected a .rrd file or 'spawn'")
    check_output_file(target, "--rerun")
    return rr


class RerunLogger:
    """Log a :class:`~t2m.pipeline.Pipeline` to Rerun after every frame (see the module docstring).

    Args:
        pipeline: the pipeline, before :meth:`~t2m.pipeline.Pipeline.run`.
        target: a ``.rrd`` path to write, or ``"spawn"`` (start a viewer).
        every_gaussians: log the Gaussians' centres every this many frames (they cost the most).
    """

    def __init__(self, pipeline: Any, target: str | Path, every_gaussians: int = 1):
        rr = check_target(target)
        self.rr, self.pipe = rr, pipeline
        self.every_gaussians = max(1, int(every_gaussians))
        self.rec = rr.RecordingStream(APP_ID)
        self.target = str(target)
        if self.target == "spawn":
            self.rec.spawn()
        else:
            path = Path(target)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.rec.save(str(path))
        self.rec.log("world", rr.ViewCoordinates.RDF, static=True)  # the camera's x right, y down, z forward
        self._centres: list[np.ndarray] = []
        self._n = 0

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
            g = p.mapper.gaussian_arrays()
            from t2m.imageops import sh_to_rgb

            self.rec.log("world/gaussians", rr.Points3D(g["means"], colors=np.clip(sh_to_rgb(g["f_dc"]), 0, 1)))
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
        """Flush the recording (the .rrd is complete after this)."""
        self.rec.flush()
        if self.target != "spawn":
            self.rec.disconnect()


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
