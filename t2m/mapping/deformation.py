"""Sparse anchor deformation carried from frame to frame (paper §2.2, eqs. 4–5).

A sparse set of anchors (control points) — a random 1 in ``subsample`` of the
Gaussian centres, extended when Gaussians are added — each carries a
translation ``t_k`` (3,) and an additive quaternion offset ``Δq_k`` (4,)
(online-endo-track's ``ExplicitSparseDeformation``: the anchor's rotation is
``normalize([1, 0, 0, 0] + Δq_k)``). Each Gaussian i is bound to its ``N``
nearest anchors (Open3D kNN on the canonical positions) with

    w_ik = exp(−α ‖x_i − P_k‖) / Σ_k' exp(−α ‖x_i − P_k'‖)       (paper eq. 5)

and deforms as

    x_i' = x_i + Σ_k w_ik t_k,     q_i' = normalize(q(Σ_k w_ik Δq_k) ⊗ q_i),

so a zero deformation (t = 0, Δq = 0) is the identity, bit for bit. The
rotation deforms the Gaussian's orientation, not its centre (as in the
predecessor; scales never deform).

The KD-tree over the anchors is built once per anchor set; neighbour lists
are recomputed only when the anchor set changes (:attr:`n_rebuilds` counts
those); Gaussians added while the anchors stay the same are bound against the
existing tree.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import open3d as o3d
import torch

from t2m.errors import InputError
from t2m.mapping.rasterizer import cpu as _cpu

__all__ = ["AnchorDeformation", "DeformationHistory", "anchor_weights", "quat_multiply", "DEFAULT_ALPHA"]

# Predecessor: w = exp(−4.5 d) with d in units of 0.1 m, i.e. α = 45 per metre.
DEFAULT_ALPHA = 45.0


def anchor_weights(dist: Any, alpha: float) -> Any:
    """Normalised interpolation weights of paper eq. 5 along the last axis.

    ``w_k ∝ exp(−α d_k)``, computed as ``exp(−α (d_k − min d))`` (the same
    normalised values, but it never underflows to 0/0 far from the anchors).

    Args:
        dist: (..., N) distances to the N nearest anchors, metres (numpy or torch).
        alpha: decay α, 1/m.
    """
    if isinstance(dist, torch.Tensor):
        e = torch.exp(-alpha * (dist - dist.min(-1, keepdim=True).values))
        return e / e.sum(-1, keepdim=True)
    d = np.asarray(dist, np.float64)
    e = np.exp(-alpha * (d - d.min(-1, keepdims=True)))
    return e / e.sum(-1, keepdims=True)


def quat_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of (..., 4) wxyz quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], -1)


class AnchorDeformation:
    """Anchors, their deformation state and the Gaussian–anchor binding.

    Args:
        k: nearest anchors per Gaussian (N of paper eq. 5).
        alpha: α of eq. 5, 1/m.
        k_anchor: neighbours of an anchor among the other anchors (for the
            rigidity, isometry and rotation losses).
        device, dtype: of the torch tensors.

    Attributes:
        anchors: (M, 3) float64 numpy canonical anchor positions P_k, metres.
        translation: (M, 3) torch t_k, metres (the optimiser's leaf).
        dquat: (M, 4) torch additive quaternion offsets Δq_k.
        nbr_idx, nbr_w: (N, k) int64 anchor indices and weights per Gaussian.
        anc_idx, anc_w, anc_d0: (M, k_anchor) neighbour anchors, their weights
            and canonical distances (isometry rest lengths), per anchor.
        n_rebuilds: how often the KD-tree and all neighbour lists were rebuilt.
    """

    def __init__(self, k: int = 4, alpha: float = DEFAULT_ALPHA, k_anchor: int = 4,
                 device: torch.device | str | None = None, dtype: torch.dtype = torch.float32):
        if k < 1 or k_anchor < 1:
            raise InputError(f"AnchorDeformation: k and k_anchor must be >= 1, got {k}, {k_anchor}")
        if not alpha >= 0:
            raise InputError(f"AnchorDeformation: alpha must be >= 0 (1/m), got {alpha}")
        self.k, self.alpha, self.k_anchor = int(k), float(alpha), int(k_anchor)
        self.device = torch.device(device) if device is not None else torch.device("cpu")
        self.dtype = dtype
        self.anchors = np.zeros((0, 3))
        self.translation = torch.zeros(0, 3, dtype=dtype, device=self.device)
        self.dquat = torch.zeros(0, 4, dtype=dtype, device=self.device)
        self.nbr_idx = torch.zeros(0, self.k, dtype=torch.int64, device=self.device)
        self.nbr_w = torch.zeros(0, self.k, dtype=dtype, device=self.device)
        self.anc_idx = torch.zeros(0, self.k_anchor, dtype=torch.int64, device=self.device)
        self.anc_w = torch.zeros(0, self.k_anchor, dtype=dtype, device=self.device)
        self.anc_d0 = torch.zeros(0, self.k_anchor, dtype=dtype, device=self.device)
        self.n_rebuilds = 0
        self._nns: Any = None
        # A stable id per anchor (never reused), so a frame's recorded state can be matched to a later set.
        self.anchor_ids = np.zeros(0, np.int64)
        self.next_id = 0

    @property
    def n_anchors(self) -> int:
        return int(self.anchors.shape[0])

    @property
    def n_bound(self) -> int:
        """Number of Gaussians bound (rows of ``nbr_idx``)."""
        return int(self.nbr_idx.shape[0])

    def _t(self, x: np.ndarray, dtype: torch.dtype | None = None) -> torch.Tensor:
        return torch.as_tensor(x, dtype=dtype or self.dtype, device=self.device)

    # ------------------------------------------------------------------ kNN
    def _knn(self, points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """(idx (P, k'), dist (P, k')) of the nearest anchors, k' = min(k, M), via the cached tree."""
        kk = min(k, self.n_anchors)
        if len(points) == 0:
            return np.zeros((0, kk), np.int64), np.zeros((0, kk))
        idx, d2 = self._nns.knn_search(o3d.core.Tensor(np.ascontiguousarray(points, np.float64)), kk)
        return idx.numpy().astype(np.int64), np.sqrt(np.maximum(d2.numpy(), 0.0))

    def _pad(self, idx: np.ndarray, dist: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Repeat the last neighbour when fewer than k anchors exist (its weight is then split)."""
        if idx.shape[1] == k:
            return idx, dist
        reps = k - idx.shape[1]
        return (np.concatenate([idx, np.repeat(idx[:, -1:], reps, 1)], 1),
                np.concatenate([dist, np.repeat(dist[:, -1:], reps, 1)], 1))

    def neighbours(self, points: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Anchor indices (P, k) and eq.-5 weights (P, k) of arbitrary canonical points."""
        if self.n_anchors == 0:
            raise InputError("AnchorDeformation.neighbours: there are no anchors yet")
        idx, dist = self._pad(*self._knn(points, self.k), self.k)
        # paper eq. 5: w_ik ∝ exp(−α ‖x_i − P_k‖), normalised over the N nearest anchors
        w = anchor_weights(dist, self.alpha)
        return self._t(idx, torch.int64), self._t(w)

    def _rebuild(self) -> None:
        """Build the KD-tree and the anchor–anchor graph of the current anchor set."""
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(np.ascontiguousarray(self.anchors)))
        self._nns.knn_index()
        self.n_rebuilds += 1
        m = self.n_anchors
        ka = self.k_anchor
        if m >= 2:
            idx, dist = self._knn(self.anchors, ka + 1)
            idx, dist = idx[:, 1:], dist[:, 1:]  # drop self
            idx, dist = self._pad(idx, dist, ka)
        else:
            idx, dist = np.zeros((m, ka), np.int64), np.zeros((m, ka))
        self.anc_idx = self._t(idx, torch.int64)
        self.anc_w = self._t(anchor_weights(dist, self.alpha) if m >= 2 else np.zeros((m, ka)))
        self.anc_d0 = self._t(dist)

    # ------------------------------------------------------------------ anchor set
    def add_anchors(self, positions: np.ndarray, translation: Any = None, dquat: Any = None) -> None:
        """Add anchors at canonical ``positions`` (P, 3) with the given state (default zero).

        The KD-tree and the anchor graph are rebuilt; call :meth:`bind` afterwards
        to recompute every Gaussian's neighbours.
        """
        positions = np.asarray(positions, np.float64).reshape(-1, 3)
        p = len(positions)
        if p == 0:
            return
        tr = torch.zeros(p, 3) if translation is None else torch.as_tensor(translation)
        dq = torch.zeros(p, 4) if dquat is None else torch.as_tensor(dquat)
        self.anchors = np.concatenate([self.anchors, positions], 0)
        self.anchor_ids = np.concatenate([self.anchor_ids, np.arange(self.next_id, self.next_id + p, dtype=np.int64)])
        self.next_id += p
        self.translation = torch.cat([self.translation.detach(), tr.to(self.translation)], 0)
        self.dquat = torch.cat([self.dquat.detach(), dq.to(self.dquat)], 0)
        self._rebuild()

    def keep_anchors(self, mask: np.ndarray) -> None:
        """Keep the anchors where ``mask`` (M,) is True; rebuilds (call :meth:`bind` after)."""
        mask = np.asarray(mask, bool)
        if mask.all():
            return
        self.anchors = self.anchors[mask]
        self.anchor_ids = self.anchor_ids[mask]
        tm = torch.as_tensor(mask, device=self.device)
        self.translation = self.translation.detach()[tm].clone()
        self.dquat = self.dquat.detach()[tm].clone()
        if self.n_anchors:
            self._rebuild()

    # ------------------------------------------------------------------ binding
    def bind(self, means: np.ndarray) -> None:
        """Recompute the neighbours of every Gaussian (canonical ``means`` (N, 3))."""
        self.nbr_idx, self.nbr_w = self.neighbours(means)

    def bind_new(self, means_new: np.ndarray) -> None:
        """Append neighbours of newly added Gaussians against the unchanged tree."""
        idx, w = self.neighbours(means_new)
        self.nbr_idx = torch.cat([self.nbr_idx, idx], 0)
        self.nbr_w = torch.cat([self.nbr_w, w], 0)

    def keep_gaussians(self, mask: torch.Tensor) -> None:
        """Drop the neighbour rows of pruned Gaussians."""
        mask = mask.to(self.device)
        self.nbr_idx = self.nbr_idx[mask].clone()
        self.nbr_w = self.nbr_w[mask].clone()

    def prune(self, keep: torch.Tensor) -> None:
        """Remove pruned Gaussians' rows, then the anchors no Gaussian uses any more.

        The kept Gaussians keep their anchors and weights (an anchor that goes is in no
        one's list; only the indices are renumbered), so their deformation is unchanged.

        Args:
            keep: (N,) bool over the Gaussians bound before pruning, True = kept.
        """
        self.keep_gaussians(keep)
        used = np.zeros(self.n_anchors, bool)
        used[np.unique(self.nbr_idx.cpu().numpy())] = True
        if not used.all() and used.any():
            self.keep_anchors(used)
            renumber = torch.as_tensor(np.cumsum(used) - 1, dtype=self.nbr_idx.dtype, device=self.nbr_idx.device)
            self.nbr_idx = renumber[self.nbr_idx]

    # ------------------------------------------------------------------ deformation
    @staticmethod
    def interpolate(values: torch.Tensor, idx: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``Σ_k w_ik values[idx_ik]`` for (M, d) values → (N, d)."""
        return (values[idx] * w[..., None]).sum(-2)

    def displacement(self, translation: torch.Tensor | None = None) -> torch.Tensor:
        """(N, 3) per-Gaussian offsets ``Δx_i = Σ_k w_ik t_k`` (paper eq. 5)."""
        t = self.translation if translation is None else translation
        return self.interpolate(t, self.nbr_idx, self.nbr_w)

    def deform(self, means: torch.Tensor, quats: torch.Tensor, translation: torch.Tensor | None = None,
               dquat: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Deformed centres and rotations of the bound Gaussians (differentiable).

        Args:
            means: (N, 3) canonical centres; quats: (N, 4) wxyz canonical rotations.
            translation, dquat: anchor state to use (default: the stored one).

        Returns:
            ``(means', quats')``; with a zero state exactly ``(means, quats)``.
        """
        if self.n_anchors == 0 or len(means) == 0:
            return means, quats
        t = self.translation if translation is None else translation
        dq = self.dquat if dquat is None else dquat
        if _cpu.fused_deform_ok(means, quats, t, dq, self.nbr_w):  # one C++ pass, same arithmetic (issue 11)
            return _cpu.deform_cpu(means, quats, t, dq, self.nbr_idx, self.nbr_w)
        means_d = means + self.interpolate(t, self.nbr_idx, self.nbr_w)
        dq_i = self.interpolate(dq, self.nbr_idx, self.nbr_w)
        ident = torch.zeros_like(dq_i)
        ident[:, 0] = 1.0
        r = ident + dq_i
        r = r / torch.linalg.vector_norm(r, dim=-1, keepdim=True)
        quats_d = quat_multiply(r, quats)
        return means_d, quats_d

    def anchor_positions(self, translation: torch.Tensor | None = None) -> torch.Tensor:
        """(M, 3) deformed anchor positions ``P_k + t_k``."""
        t = self.translation if translation is None else translation
        return self._t(self.anchors) + t

    def anchor_quats(self, dquat: torch.Tensor | None = None) -> torch.Tensor:
        """(M, 4) normalised anchor rotations ``normalize([1,0,0,0] + Δq_k)``."""
        dq = self.dquat if dquat is None else dquat
        ident = torch.zeros_like(dq)
        ident[:, 0] = 1.0
        r = ident + dq
        return r / torch.linalg.vector_norm(r, dim=-1, keepdim=True)

    def state_at(self, points: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """Interpolated (translation (P, 3), dquat (P, 4)) at canonical points (no grad)."""
        idx, w = self.neighbours(points)
        with torch.no_grad():
            return (self.interpolate(self.translation.detach(), idx, w),
                    self.interpolate(self.dquat.detach(), idx, w))

    # ------------------------------------------------------------------ state
    def snapshot(self) -> dict[str, Any]:
        """Everything a frame may change, for :meth:`restore` after a failed frame.

        The anchors and their state are copied (the optimiser steps them in
        place); the binding, the anchor graph and the KD-tree are only ever
        replaced, never changed in place, so the snapshot shares them.
        """
        return {"anchors": self.anchors.copy(), "translation": self.translation.detach().clone(),
                "dquat": self.dquat.detach().clone(), "nbr_idx": self.nbr_idx, "nbr_w": self.nbr_w,
                "anc_idx": self.anc_idx, "anc_w": self.anc_w, "anc_d0": self.anc_d0, "_nns": self._nns,
                "n_rebuilds": self.n_rebuilds, "anchor_ids": self.anchor_ids.copy(), "next_id": self.next_id}

    def restore(self, snap: dict[str, Any]) -> None:
        """Put back the state of :meth:`snapshot` (restore a snapshot once: its tensors become this object's)."""
        for name, v in snap.items():
            setattr(self, name, v)

    def state_dict(self) -> dict[str, Any]:
        """Anchors, their state and each Gaussian's binding (CPU copies).

        The binding (``nbr_idx``, ``nbr_w``) is saved rather than recomputed on
        load: Gaussians were bound where they were when added, and canonical
        centres move afterwards, so re-binding would change the deformation.
        The anchor-to-anchor lists are a function of the anchors and are rebuilt.
        """
        return {
            "anchors": self.anchors.copy(),
            "translation": self.translation.detach().cpu().clone(),
            "dquat": self.dquat.detach().cpu().clone(),
            "nbr_idx": self.nbr_idx.detach().cpu().clone(),
            "nbr_w": self.nbr_w.detach().cpu().clone(),
            "k": self.k, "alpha": self.alpha, "k_anchor": self.k_anchor,
            "anchor_ids": self.anchor_ids.copy(), "next_id": self.next_id,
        }

    def load_state_dict(self, state: dict[str, Any], means: np.ndarray | None = None) -> None:
        """Restore from :meth:`state_dict`; a state without a binding is re-bound to ``means`` (canonical)."""
        self.k, self.alpha, self.k_anchor = int(state["k"]), float(state["alpha"]), int(state["k_anchor"])
        self.anchors = np.asarray(state["anchors"], np.float64).reshape(-1, 3).copy()
        self.anchor_ids = np.asarray(state.get("anchor_ids", np.arange(self.n_anchors)), np.int64).copy()
        self.next_id = int(state.get("next_id", self.n_anchors))
        self.translation = torch.as_tensor(state["translation"]).to(self.translation).clone()
        self.dquat = torch.as_tensor(state["dquat"]).to(self.dquat).clone()
        if self.n_anchors:
            self._rebuild()
            if "nbr_idx" in state:
                self.nbr_idx = torch.as_tensor(state["nbr_idx"]).to(self.nbr_idx.device, torch.int64).clone()
                self.nbr_w = torch.as_tensor(state["nbr_w"]).to(self.anc_w).clone()
            elif means is not None and len(means):
                self.bind(means)
        else:
            self._nns = None
            self.nbr_idx = torch.zeros(0, self.k, dtype=torch.int64, device=self.device)
            self.nbr_w = torch.zeros(0, self.k, dtype=self.dtype, device=self.device)


class DeformationHistory:
    """The anchors' state after each mapped frame, keyed by stable anchor id (``t2m render --frame``).

    Per frame: the ids of the anchors that existed then and their ``t_k`` / ``Δq_k``
    (float32); once per id: the anchor's canonical position (anchors never move in
    canonical space). :meth:`state_for` gives a later anchor set its state as at
    frame T: an anchor that existed then takes its recorded values; one added after
    T takes the eq.-5 interpolation of T's anchors at its canonical position (what
    :meth:`AnchorDeformation.state_at` would have given it at T).
    """

    def __init__(self) -> None:
        self.positions: dict[int, np.ndarray] = {}
        self.frames: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def __len__(self) -> int:
        return len(self.frames)

    def record(self, frame: int, deformation: AnchorDeformation) -> None:
        """Store ``deformation``'s current anchor state as the state of ``frame``."""
        d = deformation
        for i, p in zip(d.anchor_ids.tolist(), d.anchors):
            self.positions.setdefault(int(i), np.asarray(p, np.float64).copy())
        self.frames[int(frame)] = (d.anchor_ids.astype(np.int64).copy(),
                                   d.translation.detach().cpu().numpy().astype(np.float32).copy(),
                                   d.dquat.detach().cpu().numpy().astype(np.float32).copy())

    def state_for(self, frame: int, deformation: AnchorDeformation) -> tuple[torch.Tensor, torch.Tensor]:
        """(translation (M, 3), dquat (M, 4)) of ``deformation``'s anchors as at ``frame``.

        Raises:
            InputError: ``frame`` was not recorded (names the recorded range).
        """
        if int(frame) not in self.frames:
            have = sorted(self.frames)
            rng = f"{have[0]}..{have[-1]} ({len(have)} frames)" if have else "none"
            raise InputError(f"frame {frame}: no deformation state recorded for it (recorded: {rng})")
        ids, tr, dq = self.frames[int(frame)]
        m = deformation.n_anchors
        t_out, q_out = np.zeros((m, 3), np.float32), np.zeros((m, 4), np.float32)
        pos = {int(i): k for k, i in enumerate(ids.tolist())}
        known = np.array([int(i) in pos for i in deformation.anchor_ids.tolist()], bool)
        rows = [pos[int(i)] for i in deformation.anchor_ids[known].tolist()]
        t_out[known], q_out[known] = tr[rows], dq[rows]
        if (~known).any() and len(ids):
            then = AnchorDeformation(deformation.k, deformation.alpha, deformation.k_anchor)
            then.anchors = np.stack([self.positions[int(i)] for i in ids.tolist()])
            then._rebuild()
            then.translation, then.dquat = torch.as_tensor(tr), torch.as_tensor(dq)
            t_new, q_new = then.state_at(deformation.anchors[~known])
            t_out[~known], q_out[~known] = t_new.numpy(), q_new.numpy()
        return (torch.as_tensor(t_out).to(deformation.translation),
                torch.as_tensor(q_out).to(deformation.dquat))

    def arrays(self) -> dict[str, np.ndarray]:
        """Flat numpy arrays (``np.savez``-ready; see ``docs/formats.md``, deformation history)."""
        frames = sorted(self.frames)
        ids = [self.frames[f][0] for f in frames]
        pid = np.array(sorted(self.positions), np.int64)
        return {
            "frames": np.array(frames, np.int64),
            "offsets": np.cumsum([0] + [len(i) for i in ids]).astype(np.int64),
            "anchor_ids": np.concatenate(ids) if ids else np.zeros(0, np.int64),
            "translation": np.concatenate([self.frames[f][1] for f in frames]) if ids else np.zeros((0, 3), np.float32),
            "dquat": np.concatenate([self.frames[f][2] for f in frames]) if ids else np.zeros((0, 4), np.float32),
            "position_ids": pid,
            "positions": np.stack([self.positions[int(i)] for i in pid]) if len(pid) else np.zeros((0, 3)),
        }

    @classmethod
    def from_arrays(cls, a: dict[str, Any]) -> "DeformationHistory":
        """Rebuild from :meth:`arrays`."""
        h = cls()
        off = np.asarray(a["offsets"], np.int64)
        for k, f in enumerate(np.asarray(a["frames"]).tolist()):
            s = slice(int(off[k]), int(off[k + 1]))
            h.frames[int(f)] = (np.asarray(a["anchor_ids"][s], np.int64), np.asarray(a["translation"][s], np.float32),
                                np.asarray(a["dquat"][s], np.float32))
        h.positions = {int(i): np.asarray(p, np.float64) for i, p in zip(np.asarray(a["position_ids"]).tolist(),
                                                                        np.asarray(a["positions"]))}
        return h
