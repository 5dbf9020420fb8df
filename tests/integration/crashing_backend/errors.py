"""The predictor's error tree, under the name the executor looks for."""

from predictor.errors import PredictorError

__all__ = ["PredictorError"]
