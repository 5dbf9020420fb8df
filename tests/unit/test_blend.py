"""The numpy reference blend: delta form, renormalised normals, the weight rule."""

from __future__ import annotations

import numpy as np
import pytest

from morph_gpu.blend import blend_normals, blend_positions, sanitize_weights
from morph_gpu.errors import WeightError


def test_blend_is_neutral_plus_weighted_deltas() -> None:
    """M = Mn + sum w_q (Mt_q - Mn) for two targets."""
    base = np.zeros((2, 3), np.float32)
    deltas = np.array([[[1, 0, 0], [0, 0, 0]], [[0, 2, 0], [0, 0, 4]]], np.float32)
    out = blend_positions(base, deltas, [0.5, 0.25])
    np.testing.assert_allclose(out, [[0.5, 0.5, 0.0], [0.0, 0.0, 1.0]])


def test_normals_are_renormalised_and_degenerate_keep_neutral() -> None:
    """Blended normals have unit length; a blend to zero keeps the neutral normal."""
    base = np.array([[0, 0, 1], [0, 0, 1]], np.float32)
    deltas = np.array([[[1, 0, -1], [0, 0, -1]]], np.float32)
    out = blend_normals(base, deltas, [1.0])
    np.testing.assert_allclose(out[0], [1, 0, 0], atol=1e-7)
    np.testing.assert_allclose(out[1], [0, 0, 1])


def test_weight_rule() -> None:
    """Finite weights clamp into [0, 1]; NaN, infinity and a wrong length raise WeightError."""
    np.testing.assert_array_equal(sanitize_weights([-1.0, 0.5, 3.0], 3), [0.0, 0.5, 1.0])
    for bad in ([np.nan, 0, 0], [0, np.inf, 0], [0, 0]):
        with pytest.raises(WeightError):
            sanitize_weights(bad, 3)
