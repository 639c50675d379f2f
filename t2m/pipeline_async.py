"""Mapping off the critical path: ``run.mapping_mode: async`` (MonoGS-style front end / back end split).

The main thread runs the front end on every frame (read, rectify, depth, tracks,
gate, alignment, pose graph) and hands each frame to a :class:`MappingWorker`, a
background thread that owns the mapper (torch and OpenCV release the GIL in their
kernels, so the two overlap on two cores):

- a **keyframe** job (every frame with ``run.keyframe_min_flow_px`` = 0, else the
  frames whose tracks moved that far, or ``run.keyframe_max_gap``) is mapped as in
  the synchronous loop: track-anchored deformation, joint optimisation, δξ when the
  camera moved since the last keyframe; its correspondences are chained through
  the track ids to the last keyframe;
- every other frame gets a **render-only** job: the map as it is then, rendered at
  the frame's pose, written to ``WS/renders/`` with its PSNR, so the renders and
  the per-frame figures stay complete and in order;
- **back-pressure**: at most ``run.async_queue`` keyframes wait for the mapper; a
  keyframe due while they do is, with ``run.async_full: skip_static`` (default),
  rendered only when the camera rested since the last keyframe and queued once
  the mapper takes the waiting one when it moved (new surface enters the view:
  a render-only frame would show holes at the borders); with ``skip`` rendered
  only whatever the camera did (the front end never waits for a mapping step);
  with ``wait`` always queued (every due frame mapped, the front end waits).
  Whatever the policy the front end runs at most ``run.async_max_lag`` frames
  ahead of the mapper.

**Late poses.** The mapper finishes frame t while the front end is several frames
further; its refined pose enters the pose graph for t's key at the start of the
next front-end step (``run.refine_sigma_*``, as in the synchronous loop) and iSAM2
moves the later frames. Until then the worker bridges the gap: a job carries the
front end's pose of its frame and of the last keyframe (both read when the job was
made) and the worker starts the frame from ``T_ref T_fe,ref⁻¹ T_fe``, the front
end's motion since the last keyframe applied to that keyframe's refined pose.

**Not deterministic**: which frames are mapped depends on timing. Tests and
``--resume`` use ``sync``; an async run writes the tables (trajectory, gate,
metrics) every ``run.checkpoint_every`` frames but its checkpoint only at the end
(after the worker has drained, for ``t2m export``), and ``--resume`` refuses it.

Errors in the worker surface in the main thread (the same exception, so a
:class:`~t2m.errors.T2MError` is the usual one-line error); Ctrl-C and SIGTERM
stop the worker after its current frame (:meth:`MappingWorker.close`).
"""

from __future__ import annotations

import collections
import logging
import threading
import time
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np

from t2m.geometry.se3 import se3_inverse

__all__ = ["MapJob", "MapOutcome", "MappingWorker", "AsyncMapping"]

log = logging.getLogger(__name__)

#: Seconds :meth:`MappingWorker.close` waits for the worker to finish its current frame.
JOIN_TIMEOUT_S = 60.0


@dataclass
class MapJob:
    """One frame for the worker.

    Attributes:
        t: frame index.
        frame: the rectified frame (left, right, mask).
        depth: (H, W) metres for a keyframe; None for a render-only job.
        T_w_c: (4, 4) the front end's pose of ``t`` when the job was made (rectified camera).
        ref: the last keyframe before this job (None: none yet).
        T_fe_ref: (4, 4) the front end's pose of ``ref`` when the job was made (None with ``ref``).
        gate_open: the mapper's gate (camera moved since the last keyframe).
        correspondences: tracked pairs against ``ref`` (keyframes).
    """

    t: int
    frame: Any
    depth: np.ndarray | None
    T_w_c: np.ndarray
    ref: int | None
    T_fe_ref: np.ndarray | None
    gate_open: bool
    correspondences: Any = None

    @property
    def keyframe(self) -> bool:
        return self.depth is not None


@dataclass
class MapOutcome:
    """What the worker did with a job."""

    t: int
    keyframe: bool
    status: str
    psnr: float
    n_gaussians: int
    T_w_c: np.ndarray
    pose_optimised: bool
    seconds: float
    iterations: int = 0


class MappingWorker:
    """The mapper of a run in a background thread, fed by a bounded FIFO of :class:`MapJob` s.

    Args:
        stage: the run's :class:`~t2m.pipeline.MappingStage` (the worker is its only user until :meth:`close`).
        max_keyframes: keyframe jobs waiting at most (``run.async_queue``).
        max_lag: jobs waiting at most, render-only ones included (``run.async_max_lag``).
    """

    def __init__(self, stage: Any, max_keyframes: int = 1, max_lag: int = 4):
        self.stage = stage
        self.max_keyframes, self.max_lag = max(1, int(max_keyframes)), max(1, int(max_lag))
        self._jobs: collections.deque[MapJob] = collections.deque()
        self._done: collections.deque[MapOutcome] = collections.deque()
        self._cv = threading.Condition()
        self._keys_waiting = 0
        self._busy = False
        self._stop = False
        self._error: BaseException | None = None
        self._ref: tuple[int, np.ndarray] | None = None  # (frame, pose) of the last keyframe mapped
        self._thread = threading.Thread(target=self._loop, name="t2m-mapper", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ main thread
    def keyframe_room(self) -> bool:
        """Whether a keyframe job would be queued now without waiting."""
        with self._cv:
            return self._keys_waiting < self.max_keyframes

    def submit(self, job: MapJob) -> float:
        """Queue ``job``, waiting while the queue is full; returns the seconds waited."""
        t0 = time.perf_counter()
        with self._cv:
            while self._error is None and (len(self._jobs) >= self.max_lag or
                                           (job.keyframe and self._keys_waiting >= self.max_keyframes)):
                self._cv.wait(0.1)  # short waits: Ctrl-C (a KeyboardInterrupt) gets through
            self._raise()
            self._jobs.append(job)
            self._keys_waiting += int(job.keyframe)
            self._cv.notify_all()
        return time.perf_counter() - t0

    def results(self) -> list[MapOutcome]:
        """The outcomes finished since the last call, in frame order (raises the worker's error)."""
        with self._cv:
            out = list(self._done)
            self._done.clear()
            if not out:
                self._raise()
        return out

    def drain(self) -> None:
        """Wait until every queued job is done (raises the worker's error)."""
        with self._cv:
            while self._error is None and (self._jobs or self._busy):
                self._cv.wait(0.1)
            self._raise()

    def close(self) -> None:
        """Stop the worker after its current job (queued jobs are dropped) and join it."""
        with self._cv:
            self._stop = True
            self._jobs.clear()
            self._cv.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(JOIN_TIMEOUT_S)
            if self._thread.is_alive():
                log.warning("the mapping worker did not stop within %.0f s", JOIN_TIMEOUT_S)

    def _raise(self) -> None:
        if self._error is not None:
            exc, self._error = self._error, None
            self._stop = True
            raise exc

    # ------------------------------------------------------------------ worker thread
    def _loop(self) -> None:
        while True:
            with self._cv:
                while not self._jobs and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job = self._jobs.popleft()
                self._keys_waiting -= int(job.keyframe)
                self._busy = True
                self._cv.notify_all()
            try:
                out = self._process(job)
            except BaseException as exc:  # handed to the main thread, raised there
                with self._cv:
                    self._error, self._busy = exc, False
                    self._cv.notify_all()
                return
            with self._cv:
                self._done.append(out)
                self._busy = False
                self._cv.notify_all()

    def _start_pose(self, job: MapJob) -> np.ndarray:
        """``T_ref T_fe,ref⁻¹ T_fe``: the front end's motion since the last keyframe on its refined pose."""
        if self._ref is None or job.ref is None or job.T_fe_ref is None or self._ref[0] != job.ref:
            return np.ascontiguousarray(job.T_w_c)
        return np.ascontiguousarray(self._ref[1] @ se3_inverse(job.T_fe_ref) @ job.T_w_c)

    def _process(self, job: MapJob) -> MapOutcome:
        t0 = time.perf_counter()
        T_init = self._start_pose(job)
        if job.keyframe:
            m = self.stage.process(job.t, job.frame, job.depth, T_init, job.gate_open, job.correspondences)
            self._ref = (job.t, np.asarray(m.T_w_c, np.float64).copy())
            return MapOutcome(job.t, True, str(m.status), float(m.psnr), int(m.n_gaussians), self._ref[1].copy(),
                              bool(m.pose_optimised), time.perf_counter() - t0, int(m.iterations))
        p = self.stage.render_only(job.t, job.frame, T_init)
        return MapOutcome(job.t, False, "rendered", float(p), len(self.stage.mapper.gaussians), T_init, False,
                          time.perf_counter() - t0)


class AsyncMapping:
    """The async loop's main-thread side for a :class:`~t2m.pipeline.Pipeline` (its front end, graph, records).

    :meth:`step` runs the front end on frame ``t``, queues its job and returns the
    :class:`~t2m.pipeline.FrameRecord` s completed since (in frame order);
    :meth:`finish` drains the worker and returns the rest; :meth:`close` stops it.
    """

    def __init__(self, pipe: Any):
        self.p = pipe
        rc = pipe.cfg.run
        self.full = rc.async_full
        self.worker = MappingWorker(pipe.stage, rc.async_queue, rc.async_max_lag)
        self._pending: dict[int, dict[str, Any]] = {}  # frame -> what the record needs from the front end
        self._prev: int | None = None  # the previous processed frame
        self.n_keyframes = self.n_skipped = 0  # skipped: keyframes due but rendered only (queue full)

    def _due(self, r: Any) -> tuple[bool, Any]:
        """Whether the frame is due as a keyframe, and its pairs against the last keyframe (chained by track id)."""
        p = self.p
        if r.status == "lost":  # shares nothing with the recent frames: no pose to map it at
            return False, None
        if p._key is None:
            return True, r.correspondences
        if p.cfg.run.keyframe_min_flow_px > 0:
            return p._keyframe(r.index, r)
        if p._key[0] == self._prev:  # the previous frame was the keyframe: the front end's own pairs
            return True, r.correspondences
        _, k_ids, k_pts, _ = p._key
        ids, pts, conf = p.odo.tracker.live()
        _, ia, ib = np.intersect1d(k_ids, ids, assume_unique=True, return_indices=True)
        return True, (k_pts[ia], pts[ib], conf[ib])

    def _absorb(self) -> list[Any]:
        """Refined poses that arrived go into the pose graph; returns the records now complete."""
        from t2m.pipeline import FrameRecord

        p, out = self.p, []
        for o in self.worker.results():
            if o.pose_optimised:
                p.refined[o.t] = o.T_w_c.copy()
                p.odo.add_measurement(o.t, o.T_w_c, p.cfg.run.refine_sigma_trans, p.cfg.run.refine_sigma_rot)
            d = self._pending.pop(o.t)
            seconds = {**d["seconds"], "mapping": o.seconds}
            rec = FrameRecord(frame=o.t, status=f"{d['status']}/{o.status}", gate=d["gate"],
                              sigma_theta=d["sigma_theta"], psnr=o.psnr, n_gaussians=o.n_gaussians,
                              pose_optimised=o.pose_optimised, seconds=seconds, iterations=o.iterations)
            p.records.append(rec)
            out.append(rec)
        return out

    def step(self, t: int) -> list[Any]:
        """Front end on frame ``t``, its job queued; the records completed meanwhile."""
        p = self.p
        t0 = time.perf_counter()
        done = self._absorb()  # late refined poses first: this frame chains from them
        step = p._front(t)
        r = step.result
        p._moved_since_key |= r.status == "moving"
        due, corr = self._due(r)
        # queue full: wait for the mapper (wait; skip_static when the camera moved: new surface), or render only
        key = due and (self.full == "wait" or (self.full == "skip_static" and p._moved_since_key)
                       or self.worker.keyframe_room())
        self.n_skipped += int(due and not key)
        gate_open = p._moved_since_key if key else r.status == "moving"
        ref = None if p._key is None else int(p._key[0])
        # a render-only job keeps what the render needs (the left view and the mask), not the right view
        frame = step.frame if key else SimpleNamespace(left=step.frame.left, mask=step.frame.mask)
        job = MapJob(t, frame, step.depth if key else None, np.array(r.T_w_c, np.float64),
                     ref, None if ref is None else np.array(p.odo.graph.estimate(ref), np.float64), gate_open,
                     corr if key else None)
        waited = self.worker.submit(job)
        if key:
            p._key = (t, *p.odo.tracker.live())
            p._moved_since_key, p._since_key = False, 0
            self.n_keyframes += 1
        else:
            p._since_key += 1
        self._prev = t
        seconds = {**step.seconds, "wait": waited, "total": time.perf_counter() - t0}
        self._pending[t] = {"seconds": seconds, "status": str(r.status), "gate": int(gate_open),
                            "sigma_theta": float("nan") if r.gate is None else float(r.gate.sigma_theta)}
        return done + self._absorb()

    def finish(self) -> list[Any]:
        """Wait for the worker to map and render what is queued; the last records."""
        t0 = time.perf_counter()
        self.worker.drain()
        out = self._absorb()
        log.info("async mapping: %d keyframes mapped, %d due but rendered only (queue full); drained in %.1f s",
                 self.n_keyframes, self.n_skipped, time.perf_counter() - t0)
        return out

    def close(self) -> None:
        self.worker.close()
