"""Speech to emotion magnitudes: audio decoding, sentences, Praat features, the SVR model.

The bridge-facing API::

    extraction = extract_audio(wav_bytes, spans=None, limits=None, name="utt-1")  # worker process
    analysis = predict(extraction, agent="eca", utterance="utt-1", adapter=adapter)  # main process

Streamed audio, sentence by sentence as it arrives: :func:`scan_stream` on the open part, then
:func:`finish_stream` on the whole utterance at its end (see :mod:`predictor.extract`).

Errors are :class:`PredictorError` subclasses carrying a :data:`schemas.ERROR_CODES` code.
"""

from predictor.adapt import SpeakerAdapter
from predictor.api import load_default_model, new_adapter, predict
from predictor.audio import ANALYSIS_RATE, AudioLimits
from predictor.errors import AudioLimitError, BadAudioError, ModelFileError, PredictorError
from predictor.extract import (
    Ahead,
    Extraction,
    StreamScan,
    extract_audio,
    extract_samples,
    finish_stream,
    scan_stream,
    warm_up,
)
from predictor.model import Model, load_model

__version__ = "0.1.0"

__all__ = [
    "ANALYSIS_RATE",
    "Ahead",
    "AudioLimitError",
    "AudioLimits",
    "BadAudioError",
    "Extraction",
    "Model",
    "ModelFileError",
    "PredictorError",
    "SpeakerAdapter",
    "StreamScan",
    "__version__",
    "extract_audio",
    "extract_samples",
    "finish_stream",
    "load_default_model",
    "load_model",
    "new_adapter",
    "predict",
    "scan_stream",
    "warm_up",
]
