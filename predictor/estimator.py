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


class EmotionSVR(RegressorMixin, BaseEstimator):  # type: ignore[misc]
    """StandardScaler then one RBF :class:`sklearn.svm.SVR` per output column.

    Args:
        C: SVR regularisation (shared by the outputs).
        gamma: RBF width, a float or ``"scale"`` (``1 / (n_features * X.var())`` on standardised
            X, scikit-learn's default).
        epsilon: width of the SVR's insensitive tube, in target units.
        clip: clip predictions to ``[0, 1]`` (magnitudes); off for targets of other ranges.

    Fitted attributes: ``scaler_``, ``svrs_`` (one per output), ``gamma_`` (resolved),
    ``n_outputs_``, ``n_features_in_``.
    """

    def __init__(
        self,
        C: float = 1.0,  # noqa: N803 - scikit-learn's SVR name
        gamma: float | str = "scale",
        epsilon: float = 0.1,
        clip: bool = True,
    ) -> None:
        self.C = C
        self.gamma = gamma
        self.epsilon = epsilon
        self.clip = clip

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        # Clipped to [0, 1] the score on arbitrary-range test targets is poor by design.
        tags.regressor_tags.poor_score = True
        return tags

    def fit(self, X: Any, y: Any) -> EmotionSVR:  # noqa: N803 - scikit-learn names
        """Fit the scaler and one SVR per column of ``y`` (1-D ``y`` is one output)."""
        X, y = validate_data(  # noqa: N806
            self, X, y, multi_output=True, y_numeric=True, dtype=np.float64
        )
        y2 = y.reshape(len(y), -1)
        self.n_outputs_ = y2.shape[1]
        self._y_1d = y.ndim == 1
        self.scaler_ = StandardScaler().fit(X)
        z = self.scaler_.transform(X)
        if self.gamma == "scale":
            var = float(z.var())
            self.gamma_ = 1.0 / (z.shape[1] * var) if var > 0 else 1.0
        else:
            self.gamma_ = float(self.gamma)
        self.svrs_ = [
            SVR(kernel="rbf", C=self.C, gamma=self.gamma_, epsilon=self.epsilon).fit(z, y2[:, k])
            for k in range(self.n_outputs_)
        ]
        return self

    def predict(self, X: Any) -> FloatArray:  # noqa: N803
        """Predictions, ``(n,)`` for 1-D training targets else ``(n, n_outputs)``."""
        check_is_fitted(self)
        X = validate_data(self, X, reset=False, dtype=np.float64)  # noqa: N806
        z = self.scaler_.transform(X)
        out = np.column_stack([s.predict(z) for s in self.svrs_])
        if self.clip:
            out = np.clip(out, 0.0, 1.0)
        return out[:, 0] if self._y_1d else out
