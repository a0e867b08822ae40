"""Weights of a rig that reproduce vertex frames: bounded least squares per frame, ``fit_weights``.

For frames x_t (V, 3) and a rig (neutral n, deltas D: C × 3V) the weights minimise

    E(W) = Σ_t ‖Dᵀw_t − (x_t − n)‖² / ē  +  l2 · Σ_t ‖w_t‖²  +  smooth · Σ_t ‖w_{t+1} − w_t‖²

subject to ``bounds[0] ≤ w ≤ bounds[1]``, where ē = trace(DDᵀ)/C is the rig's mean squared delta
norm: ``l2`` and ``smooth`` are dimensionless (``l2 = 1`` costs a weight of 1 what leaving one
average delta unfitted costs). The smoothness is a first-difference penalty (NVIDIA Audio2Face-3D's
"temporal smoothing" penalises change between consecutive frames the same way).

The vertices enter once: each frame is projected on the deltas (b_t = D(x_t − n), C numbers) and
the C × C Gram matrix DDᵀ is formed once; what is left per frame is a C-variable box-constrained
QP, solved exactly by a projected Newton method (Bertsekas 1982: Newton steps on the free
variables, a scaled gradient step on the ε-active ones, an Armijo search along the projection
arc) vectorised over frames. It stops when every frame's projected gradient is under
``KKT_TOLERANCE`` (relative): once the active set is found the Newton step is exact, so noise-free
weights come back to float precision, weights at a bound exactly at it. Frames still short of that
after ``MAX_NEWTON`` iterations (none in practice: a QP's active set is found in a few) are named
in the error that follows.

With ``smooth`` > 0 the frames are coupled; the block system is solved by block coordinate
descent, even frames then odd frames (each half a set of independent per-frame QPs of the kind
above, the neighbours held), until no weight moves by more than ``SMOOTH_TOLERANCE`` in a sweep or
``MAX_SWEEPS`` sweeps are done (``WeightsFit.converged`` says which). Descent on a convex objective
whose blocks are strongly convex: each sweep lowers E, and the iterates converge to its minimum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fxh_data.errors import InputError, UsageError
from fxh_data.motion.rig import Rig

DEFAULT_BOUNDS = (0.0, 1.0)  # an ARKit weight's range (channels.WEIGHT_RANGE)
KKT_TOLERANCE = 1e-10  # a frame's largest projected-gradient entry, relative to 1 + its largest |b| (scaled units)
MAX_NEWTON = 100  # projected Newton iterations per QP
ARMIJO, BACKTRACK, MAX_BACKTRACKS = 1e-4, 0.5, 40  # sufficient decrease, step factor, steps tried (1 … 2⁻³⁹)
ACTIVE_EPSILON = 1e-8  # a weight this near a bound (scaled) whose gradient points out counts as at it
SMOOTH_TOLERANCE = 1e-7  # the largest change of a weight in a sweep at which the smoothed fit stops
MAX_SWEEPS = 2000  # block coordinate descent sweeps at most
CONDITION_LIMIT = 1e-10  # smallest / largest eigenvalue of the scaled Gram matrix under which the fit is not unique
FRAMES_AT_ONCE = 256  # frames projected at once: a (frames, 3V) float64 temporary of 31 MB for V = 5023 (cache-sized)


@dataclass(frozen=True)
class WeightsFit:
    """``weights`` (T, C) float32 in the rig's order, ``residual`` (T,) float64: each frame's RMS
    over vertices of ‖fitted vertex − input vertex‖ in the rig's units (metres); ``sweeps`` the
    smoothing sweeps done (0 without smoothing) and ``converged`` whether they met SMOOTH_TOLERANCE."""

    weights: np.ndarray
    residual: np.ndarray
    sweeps: int = 0
    converged: bool = True


def fit_weights(rig: Rig, vertices: np.ndarray, *, l2: float = 0.0, smooth: float = 0.0,
                bounds: tuple[float, float] | None = DEFAULT_BOUNDS) -> WeightsFit:
    """The rig's weights for ``vertices`` (T, V, 3) on its topology (module docstring); ``bounds``
    None for unbounded least squares. InputError naming the rig for frames of another vertex
    count or a rig whose channels do not determine the weights (unless ``l2`` > 0)."""
    vertices = np.asarray(vertices)
    if vertices.ndim != 3 or vertices.shape[1:] != rig.neutral.shape:
        raise InputError(rig.source, f"frames of shape {vertices.shape[1:]} for a rig of {rig.vertices} vertices",
                         "unreadable")
    if l2 < 0 or smooth < 0 or not (np.isfinite(l2) and np.isfinite(smooth)):
        raise UsageError(f"l2 {l2} and smooth {smooth}: both must be finite and ≥ 0")
    lo, hi = (-np.inf, np.inf) if bounds is None else (float(bounds[0]), float(bounds[1]))
    if not lo < hi:
        raise UsageError(f"bounds [{lo:g}, {hi:g}]: the lower must be under the upper")
    c = len(rig.names)
    deltas = rig.deltas.reshape(c, -1).astype(np.float64)
    gram = deltas @ deltas.T
    scale = float(np.trace(gram)) / c
    if scale == 0:
        raise InputError(rig.source, "every delta of the rig is zero", "unreadable")
    hessian = gram / scale + l2 * np.eye(c)
    eig = np.linalg.eigvalsh(hessian)
    if eig[0] <= CONDITION_LIMIT * eig[-1]:
        raise InputError(rig.source, f"the rig's {c} deltas are not linearly independent (a channel is zero or a "
                         "mix of others): the weights are not unique; give an l2 weight > 0", "unreadable")
    neutral = rig.neutral.reshape(-1).astype(np.float64)
    frames = vertices.reshape(len(vertices), -1)
    rhs, energy = np.empty((len(frames), c)), np.empty(len(frames))  # b_t / ē, ‖x_t − n‖²
    for start in range(0, len(frames), FRAMES_AT_ONCE):
        offsets = frames[start:start + FRAMES_AT_ONCE] - neutral
        rhs[start:start + FRAMES_AT_ONCE] = offsets @ deltas.T / scale
        energy[start:start + FRAMES_AT_ONCE] = np.einsum("tk,tk->t", offsets, offsets)
    if smooth == 0 or len(frames) < 2:
        weights = box_qp(hessian, np.zeros(len(frames)), rhs, lo, hi, np.clip(np.zeros_like(rhs), lo, hi))
        sweeps, converged = 0, True
    else:
        weights, sweeps, converged = _smoothed(hessian, rhs, smooth, lo, hi)
    weights = weights.astype(np.float32)
    # ‖Dᵀw − r‖² = wᵀGw − 2·bᵀw + ‖r‖² of the float32 weights returned, in float64: exact to ~1e-16·‖r‖²
    # (a residual under ~1e-8 of the frame's offset from the neutral reads as that; never below 0).
    w64 = weights.astype(np.float64)
    squared = ((w64 @ gram - 2 * scale * rhs) * w64).sum(axis=1) + energy
    residual = np.sqrt(np.maximum(squared, 0.0) / rig.vertices)
    return WeightsFit(weights=weights, residual=residual, sweeps=sweeps, converged=converged)


def _smoothed(hessian: np.ndarray, rhs: np.ndarray, smooth: float, lo: float, hi: float) -> tuple[np.ndarray, int,
                                                                                                     bool]:
    """The smoothed fit by block coordinate descent, even frames then odd (module docstring):
    frame t's QP is H + smooth·n_t·I (n_t its neighbours) against b_t + smooth·Σ its neighbours' w."""
    t = len(rhs)
    neighbours = np.full(t, 2.0)
    neighbours[[0, -1]] = 1.0
    w = box_qp(hessian, np.zeros(t), rhs, lo, hi, np.clip(np.zeros_like(rhs), lo, hi))
    for sweep in range(1, MAX_SWEEPS + 1):
        moved = 0.0
        for parity in (0, 1):
            at = np.arange(parity, t, 2)
            pull = np.zeros((len(at), rhs.shape[1]))
            left, right = at - 1, at + 1
            pull[left >= 0] += w[left[left >= 0]]
            pull[right < t] += w[right[right < t]]
            new = box_qp(hessian, smooth * neighbours[at], rhs[at] + smooth * pull, lo, hi, w[at])
            moved = max(moved, float(np.abs(new - w[at]).max(initial=0.0)))
            w[at] = new
        if moved <= SMOOTH_TOLERANCE:
            return w, sweep, True
    return w, MAX_SWEEPS, False


def box_qp(hessian: np.ndarray, shift: np.ndarray, rhs: np.ndarray, lo: float, hi: float,
           start: np.ndarray) -> np.ndarray:
    """argmin over lo ≤ w ≤ hi of ½ wᵀ(H + shift_t·I)w − b_tᵀw for every frame t: ``hessian`` H
    (C, C) symmetric positive definite, ``shift`` (N,) ≥ 0, ``rhs`` b (N, C), ``start`` (N, C)
    within the bounds. Projected Newton, vectorised over the frames (module docstring)."""
    n, c = rhs.shape
    w = start.astype(np.float64, copy=True)
    diagonal = np.diag(hessian)[None, :] + shift[:, None]
    tolerance = KKT_TOLERANCE * (1.0 + np.abs(rhs).max(axis=1, initial=0.0))
    todo = np.arange(n)
    largest = float(np.linalg.eigvalsh(hessian)[-1])
    for _ in range(MAX_NEWTON):
        wt, bt, st = w[todo], rhs[todo], shift[todo]
        grad = wt @ hessian + st[:, None] * wt - bt
        projected = wt - np.clip(wt - grad, lo, hi)
        gap = np.abs(projected).max(axis=1)
        left = gap > tolerance[todo]
        if not left.any():
            return w
        todo, wt, bt, st, grad = todo[left], wt[left], bt[left], st[left], grad[left]
        eps = np.minimum(ACTIVE_EPSILON, gap[left])[:, None]
        active = ((wt <= lo + eps) & (grad > 0)) | ((wt >= hi - eps) & (grad < 0))
        free = ~active
        # The Newton system on the free weights, the active ones' rows and columns made the identity.
        system = np.where(free[:, :, None] & free[:, None, :], hessian, 0.0)
        system[:, np.arange(c), np.arange(c)] = np.where(free, diagonal[todo], 1.0)
        direction = -np.linalg.solve(system, np.where(free, grad, 0.0)[..., None])[..., 0]
        direction = np.where(free, direction, -grad / diagonal[todo])
        step = np.ones(len(todo))
        pending = np.arange(len(todo))  # the frames whose step is not yet accepted
        for _ in range(MAX_BACKTRACKS):
            trial = np.clip(wt[pending] + step[pending, None] * direction[pending], lo, hi)
            move = trial - wt[pending]
            slope = (grad[pending] * move).sum(axis=1)
            # E(w + move) − E(w) = gᵀmove + ½ moveᵀ(H + shift·I)move, exactly: no difference of large values.
            curve = 0.5 * ((move @ hessian + st[pending, None] * move) * move).sum(axis=1)
            enough = slope + curve <= ARMIJO * slope
            w[todo[pending[enough]]] = trial[enough]
            pending = pending[~enough]
            if not len(pending):
                break
            step[pending] *= BACKTRACK
        # None did (rounding, near the minimum): a projected gradient step of 1/L, which never increases E.
        w[todo[pending]] = np.clip(wt[pending] - grad[pending] / (largest + st[pending, None]), lo, hi)
    raise ArithmeticError(f"the box-constrained fit of {len(todo)} frames (the first: frame {todo[0]}) did not "
                          f"converge in {MAX_NEWTON} projected Newton iterations")
