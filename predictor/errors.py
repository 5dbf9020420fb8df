"""The one error tree of :mod:`predictor`.

::

    PredictorError                 (code from schemas.ERROR_CODES; names the file or utterance)
    ├── BadAudioError              "bad_audio": not audio, truncated, no samples, NaN/inf, bad rate
    ├── AudioLimitError            "too_large": over a named security limit (bytes, duration)
    └── ModelFileError             "internal": a model file that is corrupt, truncated, foreign or
                                   of another format version

Bad audio is the sender's fault: the bridge catches :class:`PredictorError`, publishes an
``ErrorEvent`` with :attr:`PredictorError.code` and drops that input. A model file error is an
operator's problem and stops whatever loads it. Anything else raised from this package is a bug.
"""

from __future__ import annotations

from schemas import ERROR_CODES


class PredictorError(Exception):
    """Base of every error this package raises on purpose.

    Attributes:
        code: one of :data:`schemas.ERROR_CODES`, for the ``ErrorEvent`` the bridge publishes.
        name: the file path or utterance id at fault.
        reason: what is wrong, without the name.
    """

    code: str = "internal"

    def __init__(self, name: str, reason: str) -> None:
        super().__init__(f"{name}: {reason}")
        if self.code not in ERROR_CODES:  # pragma: no cover - guards edits of this file
            raise ValueError(f"unknown error code {self.code!r}")
        self.name = name
        self.reason = reason


class BadAudioError(PredictorError):
    """The input is not decodable audio or its samples are unusable."""

    code = "bad_audio"


class AudioLimitError(PredictorError):
    """The input is over a security limit (see :class:`predictor.audio.AudioLimits`)."""

    code = "too_large"


class ModelFileError(PredictorError):
    """A model file cannot be used: corrupt, truncated, foreign, or another format version."""

    code = "internal"
