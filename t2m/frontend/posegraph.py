"""Incremental pose graph over the camera poses (GTSAM iSAM2).

One node ``X(i)`` per frame holds ``T_w_c`` of the left camera as a
``gtsam.Pose3``. Factors:

- **odometry** (:meth:`PoseGraph.add_odometry`): ``BetweenFactorPose3`` on the
  relative pose ``T_ci_cj = T_w_ci⁻¹ T_w_cj`` from the alignment (paper eq. 2),
  noise from its covariance, robust kernel;
- **static** (:meth:`PoseGraph.add_static`): a strong zero-motion
  ``BetweenFactorPose3`` (measured identity) — the static-camera constraint
  used instead of odometry when the motion gate is closed (g_t = 0);
- **prior** (:meth:`PoseGraph.add_prior`): ``PriorFactorPose3`` from a pose
  prior (clean or noisy), robust kernel, sigmas configurable;
- **anchor**: the first frame added gets a tight prior at its initial pose,
  fixing the gauge.

Tangent order: t2m's ξ = [ρ, φ] (translation first) everywhere in this API;
GTSAM's Pose3 tangent is [φ, ρ] — the 6×6 covariances are permuted here and
nowhere else. Covariances are for the right perturbation ``T = T̂ exp(ξ^)``,
GTSAM's convention (``Pose3.localCoordinates``) and that of
:func:`t2m.geometry.align.estimate_rigid_robust`.

``WS/posegraph.g2o`` is written and read by :mod:`t2m.io.g2o` (``write_g2o``,
``read_g2o``) from what :meth:`PoseGraph.current_poses` and
:meth:`PoseGraph.factor_records` give; a file read back is a :class:`G2oGraph`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from t2m.checks import as_pose
from t2m.errors import InputError
from t2m.options import RobustKernel, choices

__all__ = ["PoseGraph", "FactorRow", "GraphFactor", "G2oGraph", "KERNELS", "to_gtsam_cov",
           "from_gtsam_cov"]

log = logging.getLogger(__name__)

KERNELS = choices(RobustKernel)

# [ρ, φ] (t2m) <-> [φ, ρ] (GTSAM): the permutation is its own inverse.
_PERM = np.array([3, 4, 5, 0, 1, 2])


def to_gtsam_cov(cov_rho_phi: np.ndarray) -> np.ndarray:
    """A 6×6 covariance in t2m's [ρ, φ] order to GTSAM's [φ, ρ] order."""
    return np.asarray(cov_rho_phi, np.float64)[np.ix_(_PERM, _PERM)]


def from_gtsam_cov(cov_phi_rho: np.ndarray) -> np.ndarray:
    """A 6×6 covariance in GTSAM's [φ, ρ] order to t2m's [ρ, φ] order."""
    return np.asarray(cov_phi_rho, np.float64)[np.ix_(_PERM, _PERM)]


def _key(i: int) -> int:
    return gtsam.symbol("x", int(i))


def _pose3(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, np.float64))


def _robust(base: Any, kernel: RobustKernel, k: float) -> Any:
    if kernel == "huber":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(k), base)
    if kernel == "cauchy":
        return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(k), base)
    return base


@dataclass
class FactorRow:
    """One factor, for the inspection table of ``t2m graph``.

    Attributes:
        kind: ``anchor`` | ``prior`` | ``odometry`` | ``static``.
        keys: frame indices (one for priors, (i, j) for between-factors).
        error: the factor's cost at the current estimate (robust loss included), ``0.5 ‖e‖²`` for Gaussian.
        whitened: ‖Σ^{-1/2} e‖ of the unwhitened error (before the kernel).
        trans_residual: ‖translation part of e‖, m.
        rot_residual: ‖rotation part of e‖, rad.
        kernel: the robust kernel (``none`` for Gaussian).
    """

    kind: str
    keys: tuple[int, ...]
    error: float
    whitened: float
    trans_residual: float
    rot_residual: float
    kernel: str


@dataclass(frozen=True)
class GraphFactor:
    """One factor as added to the graph (what ``posegraph.g2o`` stores of it).

    Attributes:
        kind: ``anchor`` | ``prior`` | ``odometry`` | ``static`` (or the ``kind`` given to
            :meth:`PoseGraph.add_prior`).
        keys: (i,) for priors, (i, j) for between-factors.
        measured: (4, 4) float64 ``T_w_c`` of a prior, ``T_ci_cj`` of a between-factor.
        cov: (6, 6) float64 covariance in [ρ, φ] order (right perturbation), as used.
        kernel: the robust kernel (``none`` for Gaussian).
        kernel_k: the kernel's parameter (0 without one).
    """

    kind: str
    keys: tuple[int, ...]
    measured: np.ndarray
    cov: np.ndarray
    kernel: str
    kernel_k: float


@dataclass
class _Record:
    kind: str
    keys: tuple[int, ...]
    measured: np.ndarray  # (4, 4)
    cov: np.ndarray  # (6, 6) [ρ, φ]
    kernel: str
    kernel_k: float
    factor: Any = None


class PoseGraph:
    """iSAM2 pose graph of ``T_w_c`` per frame (see the module docstring).

    Add a frame, its factors, then :meth:`update` (once per frame online)::

        graph = PoseGraph(cfg.posegraph)
        graph.add_frame(0, T_w_c0)            # anchored
        graph.update()
        graph.add_frame(1, T_w_c1_init)
        graph.add_odometry(0, 1, T_c0_c1, cov)   # or graph.add_static(0, 1)
        graph.update()
        T_w_c1 = graph.estimate(1)

    Args:
        config: :class:`t2m.config.PoseGraphConfig` (None = defaults).
    """

    def __init__(self, config: Any = None):
        from t2m.config import PoseGraphConfig

        self.cfg = config if config is not None else PoseGraphConfig()
        for name in ("odometry_kernel", "prior_kernel"):
            if getattr(self.cfg, name) not in KERNELS:
                raise InputError(f"PoseGraph: posegraph.{name} must be one of {KERNELS}, "
                                 f"got {getattr(self.cfg, name)!r}")
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(float(self.cfg.relinearize_threshold))
        params.relinearizeSkip = int(self.cfg.relinearize_skip)
        # QR is slower than Cholesky but stays stable when the static-camera factors
        # (sigma 1e-6) meet loose odometry and prior factors in one system.
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._frames: list[int] = []
        self._initial: dict[int, np.ndarray] = {}
        self._records: list[_Record] = []
        self._estimate = gtsam.Values()

    # ------------------------------------------------------------------ building
    @property
    def frames(self) -> list[int]:
        """Frame indices with a node, in the order added."""
        return list(self._frames)

    def add_frame(self, i: int, T_w_c_init: Any) -> None:
        """Add node ``X(i)`` with initial pose ``T_w_c_init`` (4×4, camera-to-world).

        The first frame added is anchored with a prior of sigma ``anchor_sigma``
        (m and rad) at this pose. Every later frame needs a factor to an
        existing node (odometry, static or prior) before :meth:`update`.
        """
        T = as_pose(T_w_c_init, "T_w_c_init", "PoseGraph.add_frame")
        i = int(i)
        if i in self._initial:
            raise InputError(f"PoseGraph.add_frame: frame {i} already has a node")
        self._new_values.insert(_key(i), _pose3(T))
        self._initial[i] = T.copy()
        first = not self._frames
        self._frames.append(i)
        if first:
            s = float(self.cfg.anchor_sigma)
            self._add_prior_record("anchor", i, T, np.eye(6) * s * s, "none", 0.0)

    def _check_node(self, i: int, fn: str) -> int:
        i = int(i)
        if i not in self._initial:
            raise InputError(f"PoseGraph.{fn}: frame {i} has no node; call add_frame({i}, ...) first")
        return i

    def _check_cov(self, cov: Any, fn: str) -> np.ndarray:
        C = np.asarray(cov, np.float64)
        if C.shape != (6, 6) or not np.isfinite(C).all():
            raise InputError(f"PoseGraph.{fn}: covariance must be a finite (6, 6) matrix in "
                             f"[ρ, φ] order, got shape {C.shape}")
        C = 0.5 * (C + C.T)
        if np.linalg.eigvalsh(C).min() <= 0:
            raise InputError(f"PoseGraph.{fn}: covariance must be positive definite")
        return C

    def _add_prior_record(self, kind: str, i: int, T: np.ndarray, cov: np.ndarray, kernel: str,
                          k: float) -> None:
        noise = _robust(gtsam.noiseModel.Gaussian.Covariance(to_gtsam_cov(cov)), kernel, k)
        f = gtsam.PriorFactorPose3(_key(i), _pose3(T), noise)
        self._new_factors.add(f)
        self._records.append(_Record(kind, (i,), T.copy(), cov, kernel, k, f))

    def _add_between_record(self, kind: str, i: int, j: int, T: np.ndarray, cov: np.ndarray,
                            kernel: str, k: float) -> None:
        noise = _robust(gtsam.noiseModel.Gaussian.Covariance(to_gtsam_cov(cov)), kernel, k)
        f = gtsam.BetweenFactorPose3(_key(i), _key(j), _pose3(T), noise)
        self._new_factors.add(f)
        self._records.append(_Record(kind, (i, j), T.copy(), cov, kernel, k, f))

    def add_odometry(self, i: int, j: int, T_ci_cj: Any, covariance: Any, robust: bool = True) -> None:
        """Odometry between frames i and j: ``T_ci_cj = T_w_ci⁻¹ T_w_cj``.

        Args:
            i, j: frames with nodes.
            T_ci_cj: (4, 4) pose of camera j in camera i. From the alignment of
                lifted tracks: ``estimate_rigid_robust(P_cj, P_ci)`` gives it
                directly (its ``T_dst_src``), with its covariance.
            covariance: (6, 6) in [ρ, φ] order, right perturbation of T_ci_cj;
                the sigmas are floored at ``min_sigma_trans`` / ``min_sigma_rot``.
            robust: wrap the noise in ``odometry_kernel``.
        """
        i, j = self._check_node(i, "add_odometry"), self._check_node(j, "add_odometry")
        T = as_pose(T_ci_cj, "T_ci_cj", "PoseGraph.add_odometry")
        C = self._check_cov(covariance, "add_odometry")
        floor = np.r_[[self.cfg.min_sigma_trans] * 3, [self.cfg.min_sigma_rot] * 3]
        C = C + np.diag(floor ** 2)  # a floor that keeps the correlations
        kernel = self.cfg.odometry_kernel if robust else "none"
        self._add_between_record("odometry", i, j, T, C, kernel, float(self.cfg.odometry_kernel_k))

    def add_static(self, i: int, j: int, kind: str = "static") -> None:
        """Zero-motion constraint ``T_w_ci = T_w_cj`` (sigma ``static_sigma``, no kernel): g_t = 0.

        ``kind`` names it in the factor table and the g2o file (``returned``: a frame of a tissue
        excursion pinned to the rest frame afterwards, :class:`~t2m.frontend.gate.TissueReturn`).
        """
        i, j = self._check_node(i, "add_static"), self._check_node(j, "add_static")
        s = float(self.cfg.static_sigma)
        self._add_between_record(kind, i, j, np.eye(4), np.eye(6) * s * s, "none", 0.0)

    def add_prior(self, i: int, T_w_c: Any, sigmas: Any = None, robust: bool = True, kind: str = "prior") -> None:
        """Pose prior on frame i (e.g. robot kinematics, clean or noisy).

        Args:
            i: frame with a node.
            T_w_c: (4, 4) prior camera-to-world pose.
            sigmas: (6,) [ρ, φ] standard deviations (m, rad), a (6, 6)
                covariance, or None for (``prior_sigma_trans`` ×3,
                ``prior_sigma_rot`` ×3). Larger sigmas = weaker prior.
            robust: wrap the noise in ``prior_kernel``.
            kind: the label in :meth:`factors` and the g2o file (``prior``; the
                pipeline uses ``refined`` for the mapper's refined poses).
        """
        i = self._check_node(i, "add_prior")
        T = as_pose(T_w_c, "T_w_c", "PoseGraph.add_prior")
        if sigmas is None:
            sig = np.r_[[self.cfg.prior_sigma_trans] * 3, [self.cfg.prior_sigma_rot] * 3]
            C = np.diag(sig ** 2)
        else:
            s = np.asarray(sigmas, np.float64)
            if s.shape == (6,):
                if not (np.isfinite(s).all() and (s > 0).all()):
                    raise InputError("PoseGraph.add_prior: sigmas must be 6 positive numbers")
                C = np.diag(s ** 2)
            else:
                C = self._check_cov(s, "add_prior")
        kernel = self.cfg.prior_kernel if robust else "none"
        self._add_prior_record(kind, i, T, C, kernel, float(self.cfg.prior_kernel_k))

    # ------------------------------------------------------------------ solving
    def update(self, extra_iterations: int = 0) -> None:
        """Feed the new nodes and factors to iSAM2 (one Gauss–Newton step each call).

        Args:
            extra_iterations: further iSAM2 updates without new factors (each
                relinearises and re-solves; useful after a large change such as
                a robust outlier).
        """
        if self._new_values.size() == 0 and self._new_factors.size() == 0 and extra_iterations == 0:
            return
        try:
            self._isam.update(self._new_factors, self._new_values)
            for _ in range(int(extra_iterations)):
                self._isam.update()
        except RuntimeError as exc:  # e.g. an unconstrained new node (IndeterminantLinearSystem)
            raise InputError(f"PoseGraph.update: GTSAM failed ({exc}); does every new frame have a "
                             f"factor to an existing node?") from None
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        self._estimate = self._isam.calculateEstimate()

    def estimate(self, i: int) -> np.ndarray:
        """(4, 4) float64 current ``T_w_c`` of frame i (after :meth:`update`)."""
        i = self._check_node(i, "estimate")
        if not self._estimate.exists(_key(i)):
            raise InputError(f"PoseGraph.estimate: frame {i} is not optimised yet; call update()")
        return np.asarray(self._estimate.atPose3(_key(i)).matrix(), np.float64)

    def estimates(self) -> tuple[np.ndarray, np.ndarray]:
        """``(frames (T,) int64, T_w_c (T, 4, 4))`` of every optimised frame, in order added."""
        fr = [i for i in self._frames if self._estimate.exists(_key(i))]
        if not fr:
            return np.zeros(0, np.int64), np.zeros((0, 4, 4))
        return np.array(fr, np.int64), np.stack([self.estimate(i) for i in fr])

    def marginal_covariance(self, i: int) -> np.ndarray:
        """(6, 6) marginal covariance of frame i in [ρ, φ] order (right perturbation)."""
        i = self._check_node(i, "marginal_covariance")
        return from_gtsam_cov(self._isam.marginalCovariance(_key(i)))

    # ------------------------------------------------------------------ inspection
    def factors(self) -> list[FactorRow]:
        """Every factor with its error at the current estimate (the ``t2m graph`` table)."""
        values = self._estimate
        rows = []
        for r in self._records:
            if not all(values.exists(_key(k)) for k in r.keys):
                continue
            e = np.asarray(r.factor.unwhitenedError(values), np.float64)  # GTSAM order [φ, ρ]
            L = np.linalg.cholesky(np.linalg.inv(to_gtsam_cov(r.cov)))
            wh = float(np.linalg.norm(L.T @ e))
            rows.append(FactorRow(r.kind, r.keys, float(r.factor.error(values)), wh,
                                  float(np.linalg.norm(e[3:])), float(np.linalg.norm(e[:3])), r.kernel))
        return rows

    # ------------------------------------------------------------------ export
    def current_poses(self) -> dict[int, np.ndarray]:
        """Frame → (4, 4) float64 ``T_w_c`` of every node, in the order added.

        The current estimate where a frame is optimised, else its initial pose
        (what ``posegraph.g2o`` stores as vertices).
        """
        return {i: self.estimate(i) if self._estimate.exists(_key(i)) else self._initial[i].copy()
                for i in self._frames}

    def factor_records(self) -> list[GraphFactor]:
        """Every factor added, in order, as :class:`GraphFactor` (copies; the graph is unchanged)."""
        return [GraphFactor(r.kind, tuple(r.keys), r.measured.copy(), r.cov.copy(), r.kernel, float(r.kernel_k))
                for r in self._records]


@dataclass
class G2oGraph:
    """A pose graph read back from ``posegraph.g2o`` by :func:`t2m.io.g2o.read_g2o` (t2m order [ρ, φ] throughout).

    Attributes:
        poses: frame → (4, 4) T_w_c.
        edges: ``(kind, i, j, T_ci_cj, information (6, 6), kernel)``; kind
            ``odometry`` / ``static`` (``between`` for foreign g2o files).
        priors: ``(kind, i, T_w_c, information (6, 6), kernel)``; kind ``anchor`` / ``prior``.
    """

    poses: dict[int, np.ndarray] = field(default_factory=dict)
    edges: list[tuple[str, int, int, np.ndarray, np.ndarray, str]] = field(default_factory=list)
    priors: list[tuple[str, int, np.ndarray, np.ndarray, str]] = field(default_factory=list)
