"""The named options of t2m, each set declared once as a ``typing.Literal``.

The configuration (:mod:`t2m.config`) annotates its fields with these types
and validates against :func:`choices`; the code that implements an option set
annotates its arguments with the same type and checks against the same tuple.
Named values that code returns rather than takes (frame statuses) are
:class:`StrEnum` s. This module imports nothing of t2m, so every layer can use it.

Example:
    >>> choices(RobustKernel)
    ('huber', 'cauchy', 'none')
"""

from __future__ import annotations

import enum
import typing
from typing import Literal

__all__ = [
    "RobustKernel",
    "RansacSampler",
    "AlignRefine",
    "GateWeighting",
    "GateMode",
    "DepthMode",
    "LRCheck",
    "DeformInit",
    "FreezeParams",
    "FreezeOn",
    "SynthDeform",
    "SynthMotion",
    "NoiseModel",
    "NoiseLevel",
    "Device",
    "MappingMode",
    "AsyncFull",
    "MappingScaling",
    "MaskPolarity",
    "choices",
    "StrEnum",
]

#: Robust kernel on whitened residuals: the IRLS weights of the alignment and
#: the GTSAM m-estimators of the pose graph (``none`` = plain least squares).
RobustKernel = Literal["huber", "cauchy", "none"]
#: Where the RANSAC hypothesis of the alignment comes from: t2m's reference
#: sampler or COLMAP's LO-RANSAC.
RansacSampler = Literal["ransac", "pycolmap"]
#: Refinement after the 3D alignment: LM on the inliers' 2D reprojection error, or none.
AlignRefine = Literal["reprojection", "none"]
#: Weighting of the flow directions in the motion gate (paper eq. 1 is ``uniform``).
GateWeighting = Literal["uniform", "magnitude", "confidence", "magnitude_confidence"]
#: Decision rule of the motion gate: the camera-induced flow of a robust rigid fit to the
#: lifted tracks (``rigid``, t2m's default) or the paper's eq. 1 on flow directions.
GateMode = Literal["rigid", "sigma_theta"]
#: cv2.StereoSGBM mode.
DepthMode = Literal["sgbm", "sgbm_3way", "hh", "hh4"]
#: Left-right consistency check of the depth: right-view matcher, SGBM's internal one, or off.
LRCheck = Literal["right", "internal", "off"]
#: Initial anchor displacement of a frame: from the lifted tracks (paper eqs. 4-5) or zero.
DeformInit = Literal["tracks", "zero"]
#: The Gaussian parameters the visit weighting holds: all of them, or only the centres.
FreezeParams = Literal["all", "means"]
#: Where the visit weighting acts: on the gradient (the predecessor's hooks; under Adam an on/off
#: switch) or on each optimiser update (a weight).
FreezeOn = Literal["gradient", "update"]
#: Tissue deformation of the synthetic scene.
SynthDeform = Literal["none", "breathing", "tool", "heartbeat"]
#: Camera motion of the synthetic scene.
SynthMotion = Literal["static", "moving", "intermittent"]
#: Distribution of the pose-prior noise (``t2m perturb``; uniform = the public Track2Map code).
NoiseModel = Literal["uniform", "gaussian"]
#: The paper's pose-prior noise levels.
NoiseLevel = Literal["light", "heavy"]
#: Torch device of the mapper: CUDA when torch sees a GPU (else the CPU), the CPU, or CUDA (an error without one).
Device = Literal["auto", "cpu", "cuda"]
#: What a monocular depth map holds (``t2m run --monocular --depth-kind``): metres, an affine map of the depth,
#: or an affine map of the inverse depth (disparity-like, as Depth Anything V2's relative output).
DepthKind = Literal["metric", "relative", "inverse-relative"]
#: What a nonzero pixel of a sequence's masks/ marks (auto: the layout's own, tool in an EndoNeRF folder).
MaskPolarity = Literal["auto", "tissue", "tool"]
#: How ``t2m run`` maps: in the loop, frame after frame (``sync``, deterministic, resumable), or in a
#: background worker on keyframes while the front end runs ahead (``async``, docs/architecture.md).
MappingMode = Literal["sync", "async"]
#: Async mapping, a keyframe due while the mapper's queue is full: render it only and go on when the camera
#: rested since the last keyframe, else wait for the mapper (``skip_static``: new surface gets mapped); render
#: it only whatever the camera did (``skip``); or map it later and let the front end wait (``wait``).
AsyncFull = Literal["skip_static", "skip", "wait"]
#: The mapper's Gaussian budget and seeding strides at a processing size above 320x256: scaled from the
#: configured values (``auto``, :func:`t2m.config.scale_mapping_to_size`) or used as given (``fixed``).
MappingScaling = Literal["auto", "fixed"]


def choices(option_type: typing.Any) -> tuple[str, ...]:
    """The allowed values of a ``Literal`` option type, in declaration order."""
    values = typing.get_args(option_type)
    if typing.get_origin(option_type) is not Literal or not values:
        raise TypeError(f"choices: expected a Literal type, got {option_type!r}")
    return values


class StrEnum(str, enum.Enum):
    """``enum.StrEnum`` (Python 3.11) for Python 3.10 too: each member is its value as a string.

    A member compares equal to and hashes as its value, and ``str()``, f-strings
    and ``json`` write the bare value, so files that held the plain strings keep
    the same text.

    Example:
        >>> class Colour(StrEnum):
        ...     RED = "red"
        >>> Colour.RED == "red", f"{Colour.RED}", Colour("red") is Colour.RED
        (True, 'red', True)
    """

    def __str__(self) -> str:
        return str(self.value)
