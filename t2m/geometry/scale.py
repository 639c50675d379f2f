"""Scale-aware defaults: the depth range, alignment thresholds and TSDF voxel from the rig (docs/scale.md).

An endoscope sees tissue at 3–20 cm with f·B ≈ 1–4 px·m; a room-scale stereo
camera (EuRoC: f·B ≈ 50 px·m) sees walls at 1–10 m. Constants written for one
are wrong for the other (the depth range drops everything, the 2 mm inlier
threshold is below the depth noise). The scale-dependent fields of the
configuration default to ``auto`` and are resolved here, once per sequence,
from the rectified rig (``fB`` = f·B, px·m; the image width) and the
disparities of the first frame (SGBM over a wide search), in disparity pixels —
the unit in which stereo error is the same at every scale:

- ``depth.min_depth`` = fB / (2 d_near): twice the first frame's nearest
  disparity (``d_near``: its 98th percentile), i.e. half the depth of its
  nearest point, at most half the image width (a nearer point is seen by both
  views in less than half of the image); a sixth of the width where nothing
  was observed (SGBM's invalid left band grows with the search);
- ``depth.max_depth`` = fB / max(d_far / 3, 1 px): three times farther than the
  farthest point of the first frame (``d_far``: its 2nd-percentile disparity),
  never beyond 1 px of disparity;
- ``align.min_depth`` / ``align.max_depth`` = the depth range (a lifted track
  outside it has no depth anyway);
- ``align.threshold`` = 0.7 px · z0² / fB: 0.7 px of disparity error at the
  first frame's median depth z0 (depth noise grows as z²/(f·B));
- ``run.mesh_voxel`` = z / 60 at the map's median rendered depth z (resolved at
  export, :func:`mesh_scale`), ``run.mesh_trunc`` = 4 voxels.

On t2m's synthetic scenes (320×256, f·B = 1.14 px·m, tissue at 6 cm) the rule
gives the SGBM search of the old constants (disparities 5–52 → 6–53) and an
inlier threshold of 2.0 mm (was 2 mm), i.e. the endoscope values; explicit
numbers in a configuration are kept as they are.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from t2m.config import AUTO, Config
from t2m.errors import InputError

__all__ = ["ScaleInfo", "resolve_scale", "mesh_scale", "concrete", "ENDOSCOPE_FALLBACK", "wide_disparity_range",
           "search_mismatch", "NEAR_MARGIN", "MAX_NEAR_FRACTION",
           "NEAR_FRACTION", "FAR_FACTOR", "MIN_DISPARITY_PX", "THRESHOLD_PX", "VOXEL_DEPTH_RATIO", "TRUNC_VOXELS"]

#: The rule's constants (module docstring): the largest disparity searched as a fraction of the width when
#: nothing was observed; how much
#: farther than the first frame's farthest point the range reaches; the smallest disparity kept, px; the inlier
#: threshold in disparity px at the median depth; the mesh voxel as a fraction of the depth; truncation, voxels.
NEAR_FRACTION, FAR_FACTOR, MIN_DISPARITY_PX, THRESHOLD_PX, VOXEL_DEPTH_RATIO, TRUNC_VOXELS = (
    1 / 6, 3.0, 1.0, 0.7, 1 / 60, 4.0)
#: Percentiles of the first frame's disparities taken as its farthest point and its median; the least fraction
#: of pixels with a disparity for the observation to count.
FAR_PERCENTILE, MIN_VALID_FRACTION = 2.0, 0.01
#: The percentile taken as the first frame's nearest point; how much larger than its disparity the search
#: reaches; the largest disparity searched as a fraction of the width; the wide observation's reach (fraction).
NEAR_PERCENTILE, NEAR_MARGIN, MAX_NEAR_FRACTION, WIDE_FRACTION = 98.0, 2.0, 0.5, 1 / 3
#: An auto nearest depth beyond this, m, is a calibration in the wrong unit (a baseline in metres read as mm).
MAX_NEAREST_M = 100.0

#: What an ``auto`` field means where no rig was observed (a component built on its own, e.g. ``SGBMDepth(fB)``,
#: ``StereoOdometry(K)``, ``MotionGate(...)`` in a test or a script): the endoscopic constants t2m had before.
ENDOSCOPE_FALLBACK = {"depth.min_depth": 0.03, "depth.max_depth": 0.2, "align.min_depth": 0.005,
                      "align.max_depth": 0.5, "align.threshold": 0.002}


def concrete(obj: Any) -> Any:
    """A :class:`~t2m.config.Config` or its ``depth`` / ``align`` section with every ``auto`` field replaced by
    :data:`ENDOSCOPE_FALLBACK` (a copy; ``obj`` itself when nothing is ``auto``).

    The front end (:class:`t2m.chain.FrontEnd`) resolves ``auto`` for the rig first (:func:`resolve_scale`);
    this is the fallback of the components used without it.
    """
    if isinstance(obj, Config):
        keys = [k for k in ENDOSCOPE_FALLBACK if _get(obj, k) == AUTO]
        if not keys:
            return obj
        out = copy.deepcopy(obj)
        for k in keys:
            _set(out, k, ENDOSCOPE_FALLBACK[k])
        return out
    section = {"DepthConfig": "depth", "AlignConfig": "align"}.get(type(obj).__name__)
    if section is None:
        return obj
    repl = {f.name: ENDOSCOPE_FALLBACK[f"{section}.{f.name}"] for f in dataclasses.fields(obj)
            if getattr(obj, f.name) == AUTO and f"{section}.{f.name}" in ENDOSCOPE_FALLBACK}
    return dataclasses.replace(obj, **repl) if repl else obj


@dataclass
class ScaleInfo:
    """What :func:`resolve_scale` derived, for the run log and ``metrics.json``.

    Attributes:
        fB: px·m of the rectified rig.
        width: image width, px.
        disparity_far_px, disparity_median_px: the first frame's 2nd-percentile and median disparity (None
            without an observation).
        disparity_near_px: its 98th-percentile disparity (None without an observation).
        resolved: ``"section.key" -> value`` of every field that was ``auto``.
    """

    fB: float
    width: int
    disparity_far_px: float | None
    disparity_median_px: float | None
    resolved: dict[str, float]
    disparity_near_px: float | None = None

    def summary(self) -> dict[str, Any]:
        return {"fB": self.fB, "width": self.width, "disparity_far_px": self.disparity_far_px,
                "disparity_median_px": self.disparity_median_px, "disparity_near_px": self.disparity_near_px,
                "resolved": dict(self.resolved)}


def _get(cfg: Config, key: str) -> Any:
    section, name = key.split(".")
    return getattr(getattr(cfg, section), name)


def _set(cfg: Config, key: str, value: float) -> None:
    section, name = key.split(".")
    setattr(getattr(cfg, section), name, float(value))


def wide_disparity_range(fB: float, width: int) -> tuple[float, float]:
    """``(min_depth, max_depth)`` m of the wide search the first frame is observed with: 1 px .. width / 3."""
    return fB / max(width * WIDE_FRACTION, 2.0), fB / MIN_DISPARITY_PX


def search_mismatch(info: "ScaleInfo", d_min: int, d_max: int) -> str | None:
    """A one-line warning when the first frame's observed disparities lie outside the searched ``d_min..d_max``.

    None when there was no observation or the observed far..near (2nd..98th percentile) is inside the search.
    """
    lo, hi = info.disparity_far_px, info.disparity_near_px
    if lo is None or hi is None:
        return None
    out = []
    if hi > d_max:
        out.append(f"nearer than searched (up to {hi:.0f} px > {d_max} px)")
    if lo < d_min:
        out.append(f"farther than searched (down to {lo:.0f} px < {d_min} px)")
    if not out:
        return None
    return (f"the first frame's disparities {lo:.0f}..{hi:.0f} px (far..near) fall outside the {d_min}..{d_max} px "
            f"searched: {' and '.join(out)}; that tissue gets no depth (depth.min_depth / depth.max_depth, or "
            "`auto` to derive them)")


def resolve_scale(cfg: Config, fB: float, width: int, disparity: Any = None) -> tuple[Config, ScaleInfo]:
    """A copy of ``cfg`` with every ``auto`` depth/alignment field derived (module docstring).

    Args:
        cfg: the configuration (explicit numbers are kept).
        fB: f·B of the rectified rig, px·m (> 0).
        width: rectified image width, px.
        disparity: the first frame's disparities, px (any shape; <= 0 or non-finite = invalid), or None
            (then ``max_depth`` falls back to 1 px of disparity and the threshold's depth to the middle,
            in disparity, of the depth range).

    Returns:
        ``(resolved config, ScaleInfo)``; ``run.mesh_voxel`` / ``run.mesh_trunc`` stay ``auto`` here
        (:func:`mesh_scale` resolves them from the map at export).

    Raises:
        InputError: ``fB`` or ``width`` not positive, or explicit and derived values that contradict
            (``min_depth >= max_depth``).
    """
    if not (math.isfinite(fB) and fB > 0) or int(width) < 2:
        raise InputError(f"resolve_scale: need fB > 0 px*m and a width >= 2 px, got {fB}, {width}")
    out = copy.deepcopy(cfg)
    d_far, d_med, d_obs_near = _observed(disparity)
    d_near = _nearest_searched(d_obs_near, int(width))
    # (1 + 1e-9): fB / min_depth must round back to d_near, not to d_near + 1 (one more SGBM block of 16)
    derived = {"depth.min_depth": fB / d_near * (1.0 + 1e-9),
               "depth.max_depth": fB / max(d_far / FAR_FACTOR if d_far else MIN_DISPARITY_PX, MIN_DISPARITY_PX)}
    if _get(out, "depth.min_depth") == AUTO and derived["depth.min_depth"] > MAX_NEAREST_M:
        raise InputError(f"depth: f*B = {fB:.4g} px*m puts the nearest depth a {int(width)} px wide image can match "
                         f"at {derived['depth.min_depth']:.4g} m: is the calibration's baseline in millimetres "
                         "(an endoscope's is 0.5..50 mm, a room-scale rig's 50..500 mm)?")
    resolved: dict[str, float] = {}
    for key in ("depth.min_depth", "depth.max_depth"):
        if _get(out, key) == AUTO:
            _set(out, key, derived[key])
            resolved[key] = float(derived[key])
    for key, src in (("align.min_depth", "depth.min_depth"), ("align.max_depth", "depth.max_depth")):
        if _get(out, key) == AUTO:
            _set(out, key, _get(out, src))
            resolved[key] = float(_get(out, src))
    if out.align.threshold == AUTO:
        # z0: the first frame's median depth, else the middle (in disparity) of the kept range
        d0 = d_med if d_med else 0.5 * (fB / out.depth.min_depth + fB / out.depth.max_depth)
        z0 = fB / d0
        out.align.threshold = float(THRESHOLD_PX * z0 * z0 / fB)  # σ_z = z² σ_d / (f·B)
        resolved["align.threshold"] = out.align.threshold
    for lo, hi in (("depth.min_depth", "depth.max_depth"), ("align.min_depth", "align.max_depth")):
        if not _get(out, lo) < _get(out, hi):
            raise InputError(f"{lo} = {_get(out, lo):.4g} m and {hi} = {_get(out, hi):.4g} m (one of them derived "
                             f"from f*B = {fB:.4g} px*m and the first frame): need {lo} < {hi}; set both")
    return out, ScaleInfo(float(fB), int(width), d_far, d_med, resolved, d_obs_near)


def _observed(disparity: Any) -> tuple[float | None, float | None, float | None]:
    """The first frame's far (2nd percentile), median and near (98th) disparity, px; Nones without enough."""
    if disparity is None:
        return None, None, None
    d = np.asarray(disparity, np.float64).ravel()
    ok = d[np.isfinite(d) & (d > 0)]
    if ok.size < max(16, MIN_VALID_FRACTION * d.size):
        return None, None, None
    return (float(np.percentile(ok, FAR_PERCENTILE)), float(np.median(ok)),
            float(np.percentile(ok, NEAR_PERCENTILE)))


def _nearest_searched(d_obs_near: float | None, width: int) -> float:
    """The largest disparity the search reaches, px: the observed nearest with a margin, else the width bound."""
    if d_obs_near is not None:  # within half the width
        d_near = min(math.ceil(NEAR_MARGIN * d_obs_near), math.floor(width * MAX_NEAR_FRACTION))
    else:  # nothing observed
        d_near = math.floor(width * NEAR_FRACTION)
    return max(d_near, 2.0 * MIN_DISPARITY_PX)


def mesh_scale(voxel: Any, trunc: Any, depth: Any) -> tuple[float, float]:
    """``(voxel, trunc)`` m of the TSDF: explicit values kept, ``auto`` derived from the map's rendered depth.

    Args:
        voxel, trunc: ``run.mesh_voxel`` / ``run.mesh_trunc`` (numbers or ``"auto"``).
        depth: rendered depths of the map, m (any shape; <= 0 = none).

    Raises:
        InputError: a value ``auto`` with no depth to derive it from.
    """
    if voxel == AUTO:
        d = np.asarray(depth, np.float64).ravel()
        d = d[np.isfinite(d) & (d > 0)]
        if d.size == 0:
            raise InputError("run.mesh_voxel = auto: the map renders no depth to derive the voxel from")
        voxel = float(np.median(d)) * VOXEL_DEPTH_RATIO
    voxel = float(voxel)
    trunc = TRUNC_VOXELS * voxel if trunc == AUTO else float(trunc)
    return voxel, trunc
