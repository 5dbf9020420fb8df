"""Calibration of magnitudes and a per-sentence confidence, both fitted on held-out predictions.

Rules this file keeps: pure numpy (scikit-learn's isotonic regression only while fitting); what a
model stores is a fixed-shape table that inference reads with ``np.interp``; nothing here is ever
fitted on the rows it is scored on (the callers, :mod:`predictor.crossval`, pass out-of-fold
predictions of speakers the fitted model did not see).

Calibration: one monotone (isotonic, non-decreasing) map per emotion from the predicted magnitude
to the mean labelled magnitude of held-out sentences with that prediction, tabulated at
:data:`CALIBRATION_POINTS` equally spaced predictions in 0..1 and interpolated linearly between
them. A prediction of 0.6 then means "sentences predicted like this were labelled 0.6 on average",
whichever corpus they came from.

Calibration error (:func:`calibration_error`): the expected calibration error of a regression,
predictions put into ten equal-width bins of 0..1, ``sum_b n_b / n * |mean(pred_b) - mean(y_b)|``.

Confidence: how likely a sentence's five magnitudes are all right. Its score is the sentence's
mean value of a narrow RBF kernel (the model's, to the power :data:`CONFIDENCE_KERNEL_POWER`)
against the model's support vectors: a density of the training voices close to it, from the
distances the prediction computes anyway; on a log scale. An isotonic non-decreasing map, fitted
on held-out sentences, turns the score into the
observed frequency that every one of the five magnitudes was within :data:`CONFIDENCE_TOLERANCE`
of its label: ``confidence`` 0.7 reads "7 in 10 such sentences had all five magnitudes within
0.25". Tabulated at :data:`CONFIDENCE_POINTS` scores between the held-out minimum and maximum.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Predictions at which the calibration table is kept (0, 0.01, ..., 1).
CALIBRATION_POINTS = 101
#: Bins of the calibration error.
CALIBRATION_BINS = 10
#: Largest error of a magnitude that still counts as right for the confidence (half the RAVDESS
#: label step of 0.5).
CONFIDENCE_TOLERANCE = 0.25
#: Scores at which the confidence table is kept.
CONFIDENCE_POINTS = 51
#: Floor of the mean kernel value before its logarithm.
MIN_DENSITY = 1e-300
#: The confidence's kernel is the model's RBF raised to this power (``exp(-16 * gamma * d2)``):
#: narrower, so it measures how near the closest training voices are rather than the nearly
#: constant average over all of them. Screened on two outer folds (Spearman of the score with the
#: sentence's mean absolute error, powers 1 / 4 / 16 / 64): -0.23 / -0.37 / -0.48 / -0.49 and
#: -0.11 / -0.22 / -0.32 / -0.36.
CONFIDENCE_KERNEL_POWER = 16.0


def _isotonic(
    x: FloatArray, y: FloatArray, grid: FloatArray, weights: FloatArray | None = None
) -> FloatArray:
    from sklearn.isotonic import IsotonicRegression

    iso = IsotonicRegression(y_min=0.0, y_max=1.0, increasing=True, out_of_bounds="clip")
    iso.fit(x, y, sample_weight=weights)
    return np.asarray(iso.predict(grid), np.float64)


def fit_calibration(
    pred: FloatArray, truth: FloatArray, weights: FloatArray | None = None
) -> FloatArray:
    """Table ``(n_emotions, CALIBRATION_POINTS)``: calibrated magnitude at each grid prediction.

    Args:
        pred: held-out predictions ``(n, n_emotions)`` in 0..1.
        truth: their labels.
        weights: one per sentence (e.g. so that each corpus weighs the same), default equal.
    """
    grid = np.linspace(0.0, 1.0, CALIBRATION_POINTS)
    return np.vstack(
        [_isotonic(pred[:, k], truth[:, k], grid, weights) for k in range(pred.shape[1])]
    )


def identity_calibration(n_emotions: int) -> FloatArray:
    """The table that changes nothing."""
    return np.tile(np.linspace(0.0, 1.0, CALIBRATION_POINTS), (n_emotions, 1))


def calibrate(pred: FloatArray, table: FloatArray) -> FloatArray:
    """Apply a calibration table to predictions ``(n, n_emotions)``."""
    grid = np.linspace(0.0, 1.0, table.shape[1])
    p = np.asarray(pred, np.float64)
    out = np.empty_like(p)
    for k in range(p.shape[1]):
        out[:, k] = np.interp(p[:, k], grid, table[k])
    return out


def calibration_error(pred: FloatArray, truth: FloatArray, bins: int = CALIBRATION_BINS) -> float:
    """Expected calibration error of one emotion's predictions (see the module docstring)."""
    p = np.asarray(pred, np.float64)
    t = np.asarray(truth, np.float64)
    which = np.minimum((p * bins).astype(int), bins - 1)
    total = 0.0
    for b in range(bins):
        rows = which == b
        if rows.any():
            total += rows.sum() / len(p) * abs(float(p[rows].mean() - t[rows].mean()))
    return total


def density_score(mean_kernel: FloatArray) -> FloatArray:
    """The confidence's score: log of the mean kernel value against the support vectors."""
    return np.log(np.maximum(np.asarray(mean_kernel, np.float64), MIN_DENSITY))


def all_right(pred: FloatArray, truth: FloatArray) -> FloatArray:
    """1.0 where every magnitude of a sentence is within the tolerance of its label, else 0."""
    return np.asarray((np.abs(pred - truth) <= CONFIDENCE_TOLERANCE).all(axis=1), np.float64)


def fit_confidence(
    score: FloatArray, pred: FloatArray, truth: FloatArray, weights: FloatArray | None = None
) -> FloatArray:
    """Table ``(2, CONFIDENCE_POINTS)``: scores (row 0) and the confidence at each (row 1).

    Args:
        score: :func:`density_score` of held-out sentences.
        pred: their (calibrated) predictions.
        truth: their labels.
        weights: one per sentence, default equal.
    """
    s = np.asarray(score, np.float64)
    grid = np.linspace(float(s.min()), float(s.max()), CONFIDENCE_POINTS)
    if grid[-1] <= grid[0]:
        grid = grid[0] + np.linspace(0.0, 1.0, CONFIDENCE_POINTS)
    return np.vstack([grid, _isotonic(s, all_right(pred, truth), grid, weights)])


def confidence(score: FloatArray, table: FloatArray) -> FloatArray:
    """Confidence 0..1 of each sentence's score (held at the table's ends outside it)."""
    out = np.interp(np.asarray(score, np.float64), table[0], table[1])
    return np.asarray(np.clip(out, 0.0, 1.0), np.float64)
