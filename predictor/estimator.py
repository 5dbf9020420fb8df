"""The scikit-learn estimator of the emotion model (training and search; see :mod:`predictor.model`
for the shipped numpy form)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.preprocessing import StandardScaler
from sklearn.svm import SVR
from sklearn.utils.validation import check_is_fitted, validate_data

FloatArray = npt.NDArray[np.float64]

#: ``feature_weighting`` choices.
WEIGHTINGS = ("none", "relevance")
#: Smallest relevance weight before normalisation: an irrelevant feature keeps a trace of a
#: dimension, so exported scales stay finite.
MIN_WEIGHT = 1e-3


def relevance_weights(
    z: FloatArray, y: FloatArray, sample_weight: FloatArray | None = None
) -> FloatArray:
    """Per-feature weights of standardised ``z`` from their correlation with the targets.

    ``w_j = max_k |r(z_j, y_k)|`` (Pearson r with any of the outputs), floored at
    :data:`MIN_WEIGHT`, scaled so that ``mean(w**2) = 1`` (the kernel width keeps its meaning:
    gamma ~ 1 / n_features). Features linked to some emotion count more in the RBF distance;
    the many weakly linked ones no longer drown them. Computed on the training rows only
    (weighted Pearson r with ``sample_weight``).
    """
    w = np.ones(len(z)) if sample_weight is None else np.asarray(sample_weight, np.float64)
    sw = np.sqrt(w / w.sum())[:, None]
    zc = (z - np.average(z, axis=0, weights=w)) * sw
    yc = (y - np.average(y, axis=0, weights=w)) * sw
    denom = np.sqrt((zc**2).sum(axis=0))[:, None] * np.sqrt((yc**2).sum(axis=0))[None, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        r = np.where(denom > 0, np.abs(zc.T @ yc) / np.where(denom > 0, denom, 1.0), 0.0)
    w = np.maximum(r.max(axis=1), MIN_WEIGHT)
    return np.asarray(w / np.sqrt(np.mean(w**2)), np.float64)


class EmotionSVR(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """StandardScaler then one RBF :class:`sklearn.svm.SVR` per output column.

    Args:
        C: SVR regularisation (shared by the outputs).
        gamma: RBF width, a float or ``"scale"`` (``1 / (n_features * X.var())`` on standardised
            X, scikit-learn's default).
        epsilon: width of the SVR's insensitive tube, in target units.
        clip: clip predictions to ``[0, 1]`` (magnitudes); off for targets of other ranges.
        feature_weighting: ``"none"`` (every standardised feature weighs the same in the RBF
            distance) or ``"relevance"`` (:func:`relevance_weights`, learned from the training
            targets, applied after standardising).

    Fitted attributes: ``scaler_``, ``feature_weights_``, ``svrs_`` (one per output), ``gamma_``
    (resolved), ``n_outputs_``, ``n_features_in_``.
    """

    def __init__(
        self,
        C: float = 1.0,  # noqa: N803 - scikit-learn's SVR name
        gamma: float | str = "scale",
        epsilon: float = 0.1,
        clip: bool = True,
        feature_weighting: str = "none",
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.epsilon = epsilon
        self.clip = clip
        self.feature_weighting = feature_weighting

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        # Clipped to [0, 1] the score on arbitrary-range test targets is poor by design.
        tags.regressor_tags.poor_score = True
        return tags

    def fit(self, X: Any, y: Any, sample_weight: Any = None) -> EmotionSVR:  # noqa: N803
        """Fit the scaler and one SVR per column of ``y`` (1-D ``y`` is one output);
        ``sample_weight`` scales each row's C (and weighs it in the scaler and the relevance)."""
        X, y = validate_data(  # noqa: N806
            self, X, y, multi_output=True, y_numeric=True, dtype=np.float64
        )
        y2 = y.reshape(len(y), -1)
        self.n_outputs_ = y2.shape[1]
        self._y_1d = y.ndim == 1
        if self.feature_weighting not in WEIGHTINGS:
            raise ValueError(
                f"feature_weighting must be one of {WEIGHTINGS}, not {self.feature_weighting!r}"
            )
        weights = None
        if sample_weight is not None:
            weights = np.asarray(sample_weight, np.float64).reshape(-1)
            if weights.shape != (len(X),) or not (np.isfinite(weights) & (weights >= 0)).all():
                raise ValueError("sample_weight must be one finite weight >= 0 per row")
        self.scaler_ = StandardScaler().fit(X, sample_weight=weights)
        z = self.scaler_.transform(X)
        if self.feature_weighting == "relevance":
            self.feature_weights_ = relevance_weights(z, np.asarray(y2, np.float64), weights)
        else:
            self.feature_weights_ = np.ones(z.shape[1])
        z = z * self.feature_weights_
        if self.gamma == "scale":
            var = float(z.var())
            self.gamma_ = 1.0 / (z.shape[1] * var) if var > 0 else 1.0
        else:
            self.gamma_ = float(self.gamma)
        self.svrs_ = [
            SVR(kernel="rbf", C=self.C, gamma=self.gamma_, epsilon=self.epsilon).fit(
                z, y2[:, k], sample_weight=weights
            )
            for k in range(self.n_outputs_)
        ]
        return self

    def predict(self, X: Any) -> FloatArray:  # noqa: N803
        """Predictions, ``(n,)`` for 1-D training targets else ``(n, n_outputs)``."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)  # noqa: N806
        z = self.scaler_.transform(X) * self.feature_weights_
        out = np.column_stack([s.predict(z) for s in self.svrs_])
        if self.clip:
            out = np.clip(out, 0.0, 1.0)
        return out[:, 0] if self._y_1d else out
