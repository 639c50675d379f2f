"""``t2m view WS``: a local web viewer of a run's deformable map (viser; ``pip install 't2m[viz]'``).

The browser page (served by `viser <https://viser.studio>`_ on
``http://127.0.0.1:8080`` by default) shows, in the rectified left camera's world
(x right, y down, z forward at the first frame; **millimetres**, :data:`SCENE_UNIT`):

- the map as **Gaussian splats** (``/map``) *as it was at frame T*: the
  checkpoint's Gaussians added up to T, deformed with the anchor state recorded
  after T (the per-frame deformation history that ``t2m render --frame`` uses,
  :meth:`t2m.mapping.mapper.Mapper.gaussian_arrays`); optionally the TSDF
  mesh and the point cloud of the end of the run;
- the camera **trajectory** with one frustum per frame (every k-th on long runs),
  coloured by the motion gate: green open (camera moving), grey closed (static),
  red held or lost (the front end had no measurement); frame T's frustum in blue;
- the **ground truth** (the sequence's ``groundtruth.txt``, SE(3)-aligned to the
  estimate), when there is one;
- a **time slider** over the mapped frames, and in the side panel the input
  frame T and its render side by side (``input | render``: the run's render of
  T, ``WS/renders/``, else the checkpoint's map rendered as at T).

:class:`WorkspaceView` reads the workspace (nothing here writes into it) and
:meth:`WorkspaceView.refresh` re-reads what changed since the last look (file
size and modification time), so the viewer follows a run that is still being
written (``t2m run --view``; the map appears with the first checkpoint,
``run.checkpoint_every``). What is missing (no checkpoint yet, no renders, the
sequence moved, no ground truth) is said in the panel's status text.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from t2m.errors import InputError, T2MError

log = logging.getLogger(__name__)

__all__ = ["WorkspaceView", "MapViewer", "viser_available", "GATE_COLOURS", "DEFAULT_PORT", "DEFAULT_HOST",
           "covariances", "check_viewer", "check_port_free", "start_live_viewer", "stop_live_viewer"]

#: Where the viewer listens by default: this machine only (reach it from elsewhere through an SSH tunnel).
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
#: Frustum colours (RGB 0-255) by the gate's state, and of the frame the slider shows.
GATE_COLOURS = {"open": (40, 170, 70), "closed": (150, 150, 150), "held": (220, 40, 40), "current": (30, 90, 230)}
#: Scene units per metre: the browser's splat renderer holds covariances in float16, whose 6e-8 smallest step
#: would flatten sub-millimetre Gaussians given in m²; in mm² they keep their shape.
SCENE_UNIT = 1e3
#: Most frustums drawn (every k-th frame beyond it).
MAX_FRUSTUMS = 150
#: The files whose change triggers a reload: part -> paths in the workspace.
WATCHED = {"map": ("checkpoint/state.pt",), "trajectory": ("trajectory.tum", "odometry.tum", "gate.csv",
                                                            "metrics.json", "rectification.json"),
           "mesh": ("mesh.ply",), "pointcloud": ("pointcloud.ply",)}


def viser_available() -> bool:
    """Whether ``viser`` can be imported."""
    try:
        import viser  # noqa: F401
    except ImportError:
        return False
    return True


def _import_viser() -> Any:
    try:
        import viser
    except ImportError:
        raise InputError("t2m view: viser is not installed (pip install 't2m[viz]' or pip install viser)") from None
    return viser


def covariances(quats_wxyz: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(N, 3, 3) ``R diag(s²) Rᵀ`` of Gaussians with unit quaternions (N, 4) wxyz and scales (N, 3) m."""
    from t2m.geometry.se3 import quat_wxyz_to_matrix

    R = quat_wxyz_to_matrix(np.asarray(quats_wxyz, np.float64))
    s2 = np.asarray(scales, np.float64) ** 2
    return np.einsum("nij,nj,nkj->nik", R, s2, R)


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except OSError:
        return None
    return st.st_mtime_ns, st.st_size


class WorkspaceView:
    """What the viewer shows, read from workspace ``ws`` and re-read when its files change.

    Args:
        ws: the workspace folder of ``t2m run`` (it may still be empty: a run about to start).
        config: the configuration to restore the mapper with (default ``WS/config.yaml``).
        data: the sequence's new place when it moved (as ``t2m render --data``).

    Attributes (None / empty until the files exist):
        frames: (N,) frames of the trajectory; T_w_c: (N, 4, 4) rectified camera-to-world.
        gate: frame -> ``open`` / ``closed`` / ``held``.
        mapped: the frames whose deformation was recorded (the slider's values).
        gt_centres: (M, 3) ground-truth camera centres aligned to the estimate.
        K, size: the rectified intrinsics and (w, h).
        missing: part -> why it is not shown.
    """

    def __init__(self, ws: str | Path, config: Any = None, data: str | Path | None = None):
        self.ws = Path(ws)
        self._config, self.data = config, data
        self._stamps: dict[str, tuple] = {}
        self.mapper: Any = None
        self.last_frame: int | None = None
        self.mapped: list[int] = []
        self.frames = np.zeros(0, int)
        self.T_w_c = np.zeros((0, 4, 4))
        self.gate: dict[int, str] = {}
        self.gt_centres: np.ndarray | None = None
        self.K: np.ndarray | None = None
        self.size: tuple[int, int] | None = None
        self.T_rect_raw: np.ndarray | None = None
        self.missing: dict[str, str] = {}
        self._source: Any = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------ reading
    def refresh(self) -> set[str]:
        """Re-read the parts whose files changed (or appeared, or went) since the last call; returns them."""
        changed = set()
        for part, names in WATCHED.items():
            stamp = tuple(_stamp(self.ws / n) for n in names)
            if self._stamps.get(part) != stamp:
                self._stamps[part] = stamp
                changed.add(part)
        with self._lock:
            if "trajectory" in changed:
                self._load_trajectory()
            if "map" in changed:
                self._load_map()
        return changed

    def _config_now(self) -> Any:
        from t2m.config import load_config

        if self._config is not None:
            return self._config
        path = self.ws / "config.yaml"
        return load_config(path if path.is_file() else None)

    def _load_map(self) -> None:
        from t2m.stages import restore_mapper

        path = self.ws / "checkpoint" / "state.pt"
        if not path.is_file():
            self.mapper, self.mapped = None, []
            self.missing["map"] = (f"no checkpoint yet ({path}; `t2m run` writes one every run.checkpoint_every "
                                   "frames and at its end): no map to show")
            return
        try:
            mapper, state = restore_mapper(self.ws, self._config_now())
        except (T2MError, RuntimeError, EOFError, OSError) as exc:  # a checkpoint being replaced: next look
            self._stamps.pop("map", None)
            self.missing["map"] = f"checkpoint not readable ({exc})"
            return
        self.mapper, self.last_frame = mapper, int(state["last_frame"])
        self.K, self.size = np.asarray(mapper.K, np.float64), (int(mapper.width), int(mapper.height))
        if mapper.history is None:
            self.mapped = [self.last_frame]
            self.missing["map"] = ("no per-frame deformation recorded (mapping.record_deformation was off): only "
                                   "the final map")
        else:
            self.mapped = sorted(int(f) for f in mapper.history.frames)
            self.missing.pop("map", None)

    def _load_trajectory(self) -> None:
        from t2m.io.rectification import load_rectifier
        from t2m.io.trajectory import load_trajectory

        try:
            self.T_rect_raw = load_rectifier(self.ws).T_rect_raw
        except T2MError as exc:
            self.missing["trajectory"] = f"no rectification.json yet ({exc})"
            return
        for name in ("trajectory.tum", "odometry.tum"):
            if (self.ws / name).is_file():
                try:
                    traj = load_trajectory(self.ws / name)
                except T2MError as exc:  # being replaced: next look
                    self._stamps.pop("trajectory", None)
                    self.missing["trajectory"] = str(exc)
                    return
                self.frames, self.T_w_c = traj.frames, traj.to("rect", self.T_rect_raw).T_w_c
                self.missing.pop("trajectory", None)
                break
        else:
            self.missing["trajectory"] = "no trajectory.tum / odometry.tum yet"
        self._load_gate()
        self._load_ground_truth()

    def _load_gate(self) -> None:
        from t2m.frontend.odometry import UNMEASURED
        from t2m.io.gate import read_gate_csv
        from t2m.io.metrics import read_frame_records

        gate: dict[int, str] = {}
        try:
            if (self.ws / "gate.csv").is_file():
                gate = {f: "open" if g else "closed" for f, _, g in read_gate_csv(self.ws / "gate.csv")}
            if (self.ws / "metrics.json").is_file():
                for r in read_frame_records(self.ws):
                    if str(r.get("status", "")).split("/")[0] in UNMEASURED:
                        gate[int(r["frame"])] = "held"
        except T2MError as exc:
            log.debug("gate not read yet (%s)", exc)
        self.gate = gate

    def _load_ground_truth(self) -> None:
        from t2m.eval.evaluate import load_ground_truth
        from t2m.eval.trajectory_metrics import trajectory_errors
        from t2m.io.rectification import resolve_source

        self.gt_centres = None
        try:
            stamps, T_gt, _ = load_ground_truth(resolve_source(self.ws, self.data)[0])
        except T2MError as exc:
            self.missing["ground truth"] = f"no ground truth ({exc})"
            return
        gt = {int(round(s)): T for s, T in zip(stamps, T_gt)}
        both = [i for i, f in enumerate(self.frames) if int(f) in gt]
        if len(both) < 2:
            self.missing["ground truth"] = "fewer than two frames with ground truth"
            return
        # the raw left camera's centre equals the rectified one's: align the centres in the estimate's world
        T_raw = self.T_w_c[both] @ self.T_rect_raw
        G = np.stack([gt[int(self.frames[i])] for i in both])
        A = trajectory_errors(G, T_raw).T_gt_est  # ground truth onto the estimate
        self.gt_centres = G[:, :3, 3] @ A[:3, :3].T + A[:3, 3]
        self.missing.pop("ground truth", None)

    # ------------------------------------------------------------------ what a frame shows
    def nearest_mapped(self, t: float) -> int | None:
        """The mapped frame nearest ``t`` (None before the first checkpoint)."""
        if not self.mapped:
            return None
        return min(self.mapped, key=lambda f: (abs(f - t), f))

    def pose(self, t: int) -> np.ndarray | None:
        """Frame ``t``'s rectified camera-to-world pose (None when the trajectory lacks it)."""
        hit = np.flatnonzero(self.frames == t)
        return self.T_w_c[hit[0]] if len(hit) else None

    def splats(self, t: int | None) -> dict[str, np.ndarray] | None:
        """The Gaussians as at mapped frame ``t`` (None: the checkpoint's state) for viser; None without a map.

        Returns ``centers`` (N, 3) mm, ``covariances`` (N, 3, 3) mm², ``rgbs`` (N, 3) in [0, 1],
        ``opacities`` (N, 1), float32.
        """
        with self._lock:
            if self.mapper is None:
                return None
            frame = t if t is not None and self.mapper.history is not None else None
            g = self.mapper.gaussian_arrays(frame)
        from t2m.imageops import sh_to_rgb

        k = SCENE_UNIT
        return {"centers": (k * g["means"]).astype(np.float32),
                "covariances": covariances(g["quats_wxyz"], k * np.exp(g["log_scales"])).astype(np.float32),
                "rgbs": np.clip(sh_to_rgb(g["f_dc"]), 0, 1).astype(np.float32),
                "opacities": (1.0 / (1.0 + np.exp(-g["opacity_logits"])))[:, None].astype(np.float32)}

    def render(self, t: int) -> np.ndarray | None:
        """(H, W, 3) uint8 render of frame ``t``: the run's own (``WS/renders/t``), else the map as at ``t``.

        The run wrote each processed frame's render when it mapped it: reading it costs a PNG,
        where rendering the checkpoint's map costs a rasterization (a live viewer must stay cheap).
        """
        from t2m.imageops import to_uint8

        path = self.ws / "renders" / f"{t:06d}.png"
        if path.is_file():
            from t2m.io.sources import read_image_rgb

            try:
                return to_uint8(read_image_rgb(path))
            except T2MError:  # being written: render the map instead
                pass
        T = self.pose(t)
        with self._lock:
            if self.mapper is not None and T is not None and t in self.mapped and self.mapper.history is not None:
                return to_uint8(np.clip(self.mapper.render(T, frame=t)["rgb"], 0, 1))
        return None

    def input_frame(self, t: int) -> np.ndarray | None:
        """(H, W, 3) uint8 rectified left view of frame ``t`` (None when the sequence cannot be read)."""
        from t2m.imageops import to_uint8
        from t2m.io.rectification import open_rectified

        try:
            if self._source is None:
                self._source = open_rectified(self.ws, self.data)
            if t >= len(self._source):
                return None
            img = to_uint8(self._source.frame(t).left)
            self.missing.pop("inputs", None)
            return img
        except T2MError as exc:
            self.missing["inputs"] = f"input frames not readable ({exc})"
            return None

    def status(self) -> str:
        """Markdown lines of what is loaded and what is missing."""
        lines = [f"**{self.ws.name}**: {len(self.frames)} frames on the trajectory, "
                 f"{len(self.mapped)} with a recorded map state"
                 + (f", checkpoint of frame {self.last_frame}" if self.last_frame is not None else "")]
        missing = dict(self.missing)
        if not (self.ws / "renders").is_dir():
            missing["renders"] = (f"no renders yet ({self.ws / 'renders'}, written as `t2m run` maps each frame): "
                                  "the render tile shows the checkpoint's map, or nothing before it")
        lines += [f"- *{part}*: {why}" for part, why in sorted(missing.items())]
        return "\n".join(lines)

    def close(self) -> None:
        if self._source is not None:
            self._source.close()
            self._source = None


def _side_by_side(left: np.ndarray | None, right: np.ndarray | None, size: tuple[int, int]) -> np.ndarray:
    """``left | right`` (uint8 RGB), a dark tile standing in for a missing one."""
    w, h = size
    tiles = []
    for img in (left, right):
        if img is None or img.shape[:2] != (h, w):
            img = np.full((h, w, 3), 40, np.uint8)
        tiles.append(img)
    return np.concatenate([tiles[0], np.full((h, 4, 3), 255, np.uint8), tiles[1]], axis=1)


class MapViewer:
    """The viser server of :class:`WorkspaceView` (see the module docstring).

    Args:
        ws: the workspace.
        host: interface to listen on (``127.0.0.1``: this machine only).
        port: TCP port (viser takes the next free one when it is busy; :attr:`url` says which).
        config: the configuration to restore the mapper with (default ``WS/config.yaml``).
        data: the sequence's new place when it moved.
        poll_s: seconds between two looks at the workspace's files.
    """

    def __init__(self, ws: str | Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, config: Any = None,
                 data: str | Path | None = None, poll_s: float = 2.0):
        viser = _import_viser()
        self.view = WorkspaceView(ws, config, data)
        self.poll_s = float(poll_s)
        self.server = viser.ViserServer(host=host, port=int(port), label="t2m view", verbose=False)
        self.host = host
        self._frustums: dict[int, Any] = {}
        self._handles: dict[str, Any] = {}
        self._mapped_max: int | None = None
        self._pending = False
        self._shown: int | None = None
        self._busy = threading.Lock()
        self._polling = threading.Lock()
        self._build_gui()
        self.server.scene.set_up_direction("-y")
        self.update(self.view.refresh())
        self.server.on_client_connect(lambda _client: self.poll())

    @property
    def url(self) -> str:
        host = "localhost" if self.host in ("127.0.0.1", "localhost", "::1") else self.host
        return f"http://{host}:{self.server.get_port()}"

    def _build_gui(self) -> None:
        gui = self.server.gui
        self.status = gui.add_markdown("loading ...")
        self.slider = gui.add_slider("frame T", min=0, max=1, step=1, initial_value=0, disabled=True,
                                     hint="the map as it was at mapped frame T")
        self.frame_text = gui.add_markdown("")
        self.image = gui.add_image(np.zeros((8, 17, 3), np.uint8), label="input | render at T")
        with gui.add_folder("layers"):
            self.show_map = gui.add_checkbox("Gaussians", True)
            self.show_frustums = gui.add_checkbox("trajectory and frustums", True)
            self.show_gt = gui.add_checkbox("ground truth", True)
            self.show_mesh = gui.add_checkbox("mesh (end of run)", False)
            self.show_cloud = gui.add_checkbox("point cloud (end of run)", False)
        gui.add_markdown("frustums: green gate open (moving) · grey closed (static) · red held or lost · blue frame T")
        self.slider.on_update(lambda _: self.show_frame(int(self.slider.value)))
        self.show_map.on_update(lambda _: self._toggle_map())
        self.show_gt.on_update(lambda _: self._draw_trajectory())
        self.show_frustums.on_update(lambda _: self._draw_trajectory())
        self.show_mesh.on_update(lambda _: self._draw_ply("mesh"))
        self.show_cloud.on_update(lambda _: self._draw_ply("pointcloud"))

    def _toggle_map(self) -> None:
        if self.show_map.value:
            self._shown = None
            self.show_frame(int(self.slider.value))
        else:
            self._remove("/map")

    def _remove(self, name: str) -> None:
        handle = self._handles.pop(name, None)
        if handle is not None:
            handle.remove()

    def _keep(self, name: str, handle: Any) -> None:
        """Hold the scene node ``name`` (viser replaces a node added under the same name)."""
        self._handles[name] = handle

    # ------------------------------------------------------------------ drawing
    def update(self, changed: set[str]) -> None:
        """Redraw the parts that changed (the result of :meth:`WorkspaceView.refresh`)."""
        v = self.view
        if "map" in changed and v.mapped:
            self.slider.min, self.slider.max = v.mapped[0], max(v.mapped[-1], v.mapped[0] + 1)
            self.slider.step = _common_step(v.mapped)
            self.slider.disabled = len(v.mapped) < 2
            follow = self._shown is None or self._shown == self._mapped_max
            self._mapped_max = v.mapped[-1]
            if follow:  # a live run: keep showing its newest state
                self.slider.value = v.mapped[-1]
            self._shown = None
            self.show_frame(int(self.slider.value))
        if "trajectory" in changed or "map" in changed:
            first = not self._frustums
            self._draw_trajectory()
            if first:
                self.look_from_first_camera()
        for part in ("mesh", "pointcloud"):
            if part in changed:
                self._draw_ply(part)
        self.status.content = v.status()

    def show_frame(self, t: int) -> None:
        """Show the map as at the mapped frame nearest ``t``, its frustum highlighted, input | render.

        A call while a frame is being drawn (the slider dragged) is not lost: the drawing
        goes on to the slider's latest value.
        """
        if not self._busy.acquire(blocking=False):
            self._pending = True
            return
        try:
            while True:
                self._pending = False
                self._draw_frame(t)
                if not self._pending:
                    break
                t = int(self.slider.value)
        finally:
            self._busy.release()

    def _draw_frame(self, t: int) -> None:
        v = self.view
        f = v.nearest_mapped(t)
        if f is None or f == self._shown:
            return
        self._shown = f
        if self.show_map.value:
            sp = v.splats(f)
            if sp is not None and len(sp["centers"]):
                self._keep("/map", self.server.scene.add_gaussian_splats("/map", **sp))
        self.image.image = _side_by_side(v.input_frame(f), v.render(f), v.size or (64, 48))
        self.frame_text.content = (f"frame **{f}**: gate {v.gate.get(f, '?')}; "
                                   f"{len(v.mapped)} mapped frames {v.mapped[0]}..{v.mapped[-1]}")
        self._highlight(f)
        self.status.content = v.status()

    def _scale(self) -> float:
        """Frustum size (scene units): a tenth of the camera's distance to the map's centre or of the path."""
        v = self.view
        if len(v.T_w_c) == 0:
            return 5.0
        c = SCENE_UNIT * v.T_w_c[:, :3, 3]
        extent = float(np.linalg.norm(c.max(0) - c.min(0)))
        sp = None if v.mapper is None else v.mapper.gaussians.means
        if sp is not None and len(sp):
            extent = max(extent, float(np.linalg.norm(SCENE_UNIT * sp.mean(0).cpu().numpy() - c[0])))
        return max(0.1 * extent, 1.0)

    def _draw_trajectory(self) -> None:
        from t2m.geometry.se3 import matrix_to_quat_wxyz

        v, scene = self.view, self.server.scene
        for h in self._frustums.values():
            h.remove()
        self._frustums = {}
        self._remove("/trajectory")
        self._remove("/ground_truth")
        if not self.show_frustums.value or len(v.frames) == 0:
            return
        c = SCENE_UNIT * v.T_w_c[:, :3, 3]
        if len(c) > 1:
            self._keep("/trajectory", scene.add_line_segments(
                "/trajectory", np.stack([c[:-1], c[1:]], axis=1).astype(np.float32), (30, 30, 30),
                thickness=2.0, thickness_units="screen"))
        if self.show_gt.value and v.gt_centres is not None and len(v.gt_centres) > 1:
            g = SCENE_UNIT * v.gt_centres
            self._keep("/ground_truth", scene.add_line_segments(
                "/ground_truth", np.stack([g[:-1], g[1:]], axis=1).astype(np.float32), (230, 160, 0),
                thickness=2.0, thickness_units="screen"))
        w, h = v.size or (4, 3)
        fy = float(v.K[1, 1]) if v.K is not None else float(h)
        fov, aspect, scale = 2.0 * math.atan(0.5 * h / fy), w / h, self._scale()
        step = max(1, math.ceil(len(v.frames) / MAX_FRUSTUMS))
        for i in range(0, len(v.frames), step):
            f, T = int(v.frames[i]), v.T_w_c[i]
            self._frustums[f] = scene.add_camera_frustum(
                f"/cameras/{f:06d}", fov=fov, aspect=aspect, scale=scale, thickness=1.5, thickness_units="screen",
                color=GATE_COLOURS[v.gate.get(f, "closed")], wxyz=matrix_to_quat_wxyz(T[:3, :3]),
                position=SCENE_UNIT * T[:3, 3])
        if self._shown is not None:
            self._highlight(self._shown)

    def _highlight(self, f: int) -> None:
        from t2m.geometry.se3 import matrix_to_quat_wxyz

        v = self.view
        T = v.pose(f)
        self._remove("/current")
        if T is None or not self.show_frustums.value:
            return
        w, h = v.size or (4, 3)
        fy = float(v.K[1, 1]) if v.K is not None else float(h)
        self._keep("/current", self.server.scene.add_camera_frustum(
            "/current", fov=2.0 * math.atan(0.5 * h / fy), aspect=w / h, scale=1.3 * self._scale(), thickness=3.0,
            thickness_units="screen", color=GATE_COLOURS["current"], wxyz=matrix_to_quat_wxyz(T[:3, :3]),
            position=SCENE_UNIT * T[:3, 3]))

    def _draw_ply(self, part: str) -> None:
        box = self.show_mesh if part == "mesh" else self.show_cloud
        self._remove(f"/{part}")
        path = self.view.ws / f"{part}.ply"
        if not box.value:
            return
        if not path.is_file():
            self.view.missing[part] = f"{path} not found (written at the end of `t2m run`, by `t2m export`)"
            self.status.content = self.view.status()
            return
        import open3d as o3d

        if part == "mesh":
            m = o3d.io.read_triangle_mesh(str(path))
            verts = (SCENE_UNIT * np.asarray(m.vertices)).astype(np.float32)
            handle = self.server.scene.add_mesh_simple("/mesh", verts, np.asarray(m.triangles, np.uint32),
                                                       color=(200, 120, 110), opacity=0.8, side="double")
        else:
            pc = o3d.io.read_point_cloud(str(path))
            pts = (SCENE_UNIT * np.asarray(pc.points)).astype(np.float32)
            cols = np.asarray(pc.colors, np.float32) if pc.has_colors() else np.full_like(pts, 0.6)
            handle = self.server.scene.add_point_cloud("/pointcloud", pts, cols, point_size=0.02 * self._scale())
        self.view.missing.pop(part, None)
        self._keep(f"/{part}", handle)

    def look_from_first_camera(self) -> None:
        """Point the initial view of new browsers from behind the first camera at the map."""
        v = self.view
        if len(v.T_w_c) == 0:
            return
        T = v.T_w_c[0]
        c, y, z = SCENE_UNIT * T[:3, 3], T[:3, 1], T[:3, 2]
        d = 10 * self._scale()  # about the camera's distance to the map
        cam = self.server.initial_camera  # behind and above the first camera, looking at the map's centre
        cam.position, cam.look_at, cam.up = tuple(c - 0.8 * d * z - 0.6 * d * y), tuple(c + d * z), tuple(-y)

    # ------------------------------------------------------------------ serving
    def poll(self) -> set[str]:
        """Look at the workspace once and redraw what changed; returns the parts that changed."""
        with self._polling:
            changed = self.view.refresh()
            if changed:
                self.update(changed)
        return changed

    def serve(self, stop: threading.Event | None = None, duration_s: float | None = None) -> None:
        """:meth:`poll` every ``poll_s`` while a browser is connected, until ``stop`` is set or ``duration_s``.

        With no browser connected nothing is read (a live run's checkpoints cost the viewer nothing);
        a browser that connects gets the workspace's state of that moment.
        """
        t0 = time.monotonic()
        while not (stop is not None and stop.is_set()):
            if duration_s is not None and time.monotonic() - t0 >= duration_s:
                break
            time.sleep(self.poll_s) if stop is None else stop.wait(self.poll_s)
            if self.server.get_clients():
                self.poll()

    def close(self) -> None:
        self.view.close()
        self.server.stop()


def _common_step(frames: list[int]) -> int:
    """The slider's step: the mapped frames' common spacing (1 when they are irregular)."""
    d = np.diff(frames)
    return int(np.gcd.reduce(d)) if len(d) and (d > 0).all() else 1


#: Niceness of the viewer ``t2m run --view`` starts beside the run: the run keeps the CPU it needs.
LIVE_NICE = 10


def check_viewer() -> None:
    """InputError (one line) when the viewer cannot run here (viser missing): before a run starts."""
    _import_viser()


def _lower_priority() -> None:  # pragma: no cover - runs in the child
    import os

    os.nice(LIVE_NICE)


def start_live_viewer(ws: str | Path, port: int = DEFAULT_PORT, host: str = DEFAULT_HOST,
                      poll_s: float = 2.0, wait_s: float = 60.0) -> Any:
    """``t2m view WS`` in a child process beside a run (``t2m run --view``); returns the ``Popen``.

    Returns once the child listens on ``port`` (at most ``wait_s``; a warning otherwise), so
    the URL works when the run starts; ``port`` should be free (:func:`check_port_free`).

    The child runs at niceness :data:`LIVE_NICE` with one thread for OpenMP / BLAS / torch, and
    only reads the workspace (a checkpoint when one is written), so the run keeps its speed;
    it stops with the parent (``PR_SET_PDEATHSIG`` where Linux has it, else with the run's
    ``finally``). Its URL line goes to the terminal.
    """
    import os
    import subprocess
    import sys

    env = dict(os.environ)
    for key in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        env[key] = "1"
    env["OMP_WAIT_POLICY"] = "PASSIVE"
    cmd = [sys.executable, "-m", "t2m", "view", str(ws), "--port", str(int(port)), "--host", host,
           "--poll", str(poll_s), "-q"]
    proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, preexec_fn=_child_setup)
    _wait_listening(proc, host, int(port), wait_s)
    return proc


def check_port_free(host: str, port: int, option: str = "--view") -> None:
    """InputError when ``host:port`` is taken (another viewer?): the live viewer must get that very port."""
    import socket

    with socket.socket() as s:
        try:
            s.bind((host, int(port)))
        except OSError as exc:
            raise InputError(f"{option} {port}: {host}:{port} is in use ({exc.strerror or exc}); "
                             "pick another port") from None


def _wait_listening(proc: Any, host: str, port: int, wait_s: float) -> None:
    """Wait until the child accepts connections (so the URL works before the run starts), at most ``wait_s``."""
    import socket

    t0 = time.monotonic()
    while time.monotonic() - t0 < wait_s:
        if proc.poll() is not None:
            log.warning("the viewer stopped at start (exit status %s); the run goes on without it", proc.returncode)
            return
        with socket.socket() as s:
            s.settimeout(1.0)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.2)
    log.warning("the viewer did not answer on %s:%d within %.0f s; the run goes on", host, port, wait_s)


def _child_setup() -> None:  # pragma: no cover - runs in the child
    import ctypes
    import signal

    _lower_priority()
    try:  # die with the run, however it dies
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


def stop_live_viewer(proc: Any, timeout: float = 10.0) -> None:
    """SIGTERM the child of :func:`start_live_viewer` and wait for it (SIGKILL after ``timeout``)."""
    import subprocess

    if proc is None or proc.poll() is not None:
        return
    proc.terminate()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
