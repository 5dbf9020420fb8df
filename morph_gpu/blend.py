"""The numpy reference blend: the paper's M = Mn + sum_q w_q (Mt_q - Mn), in delta form.

glTF stores each target as a delta (target minus neutral, glTF 2.0 section 3.7.2.2), so the blend
is ``base + weights @ deltas``. Normals are blended the same way and renormalised. The GPU path in
:mod:`morph_gpu.render` is tested against these functions.

Weight rule (one rule for every entry point): a weight vector must have one entry per target; a
NaN or infinite weight is rejected with :class:`~morph_gpu.errors.WeightError` (it means a bug or
garbage upstream, and silently drawing something would hide it); finite weights are clamped into
[0, 1], the range of the paper's emotion magnitudes and of ARKit blendshape coefficients.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from morph_gpu.errors import WeightError
from morph_gpu.model import F32

#: Normals shorter than this after blending keep the neutral normal (degenerate blend).
_MIN_NORMAL_LENGTH = 1e-12
#: Up to this many active targets are added one by one instead of gathered.
_FEW_ACTIVE = 8


def sanitize_weights(weights: npt.ArrayLike, target_count: int) -> F32:
    """Check and clamp a weight vector by the module's weight rule.

    Args:
        weights: one weight per target.
        target_count: the number of targets T.

    Returns:
        A float32 copy clamped into [0, 1].

    Raises:
        WeightError: wrong shape, or a NaN or infinite entry.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.shape != (target_count,):
        raise WeightError(f"expected {target_count} weights, got shape {w.shape}")
    if not np.all(np.isfinite(w)):
        bad = int(np.flatnonzero(~np.isfinite(w))[0])
        raise WeightError(f"weight {bad} is not finite ({w[bad]!r})")
    return np.clip(w, 0.0, 1.0).astype(np.float32)


def blend_positions(base: F32, deltas: F32, weights: npt.ArrayLike) -> F32:
    """Blend positions: ``base + sum_q w_q * deltas[q]``.

    Args:
        base: (N, 3) neutral positions.
        deltas: (T, N, 3) target-minus-neutral deltas.
        weights: T weights (see the module's weight rule).

    Returns:
        (N, 3) float32 blended positions.
    """
    w = sanitize_weights(weights, deltas.shape[0])
    out = base.astype(np.float32, copy=True)
    active = np.flatnonzero(w)
    count = deltas.shape[0]
    flat = out.reshape(-1)
    if active.size == count and count:
        # One matrix-vector product over (T, 3N): BLAS, no copy of the deltas.
        flat += w @ deltas.reshape(count, -1)
    elif active.size <= _FEW_ACTIVE:
        for q in active:  # a few scaled adds beat gathering the active rows
            flat += w[q] * deltas[q].reshape(-1)
    else:
        flat += w[active] @ deltas[active].reshape(active.size, -1)
    return out


def blend_normals(base: F32, deltas: F32, weights: npt.ArrayLike) -> F32:
    """Blend normals like positions, then renormalise to unit length.

    A normal that blends to (near) zero length keeps its neutral value.

    Returns:
        (N, 3) float32 unit normals.
    """
    n = blend_positions(base, deltas, weights)
    length = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
    ok = length > _MIN_NORMAL_LENGTH
    return np.where(ok, n / np.where(ok, length, 1.0), base).astype(np.float32)
