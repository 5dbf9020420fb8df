"""The cheap half of the predictor: features to magnitudes, in the caller's process.

:func:`predict` turns an :class:`~predictor.extract.Extraction` into a :class:`schemas.Analysis`
(< 1 ms per sentence: one kernel product for all five emotions).
"""

from __future__ import annotations

import functools
from importlib import resources
from pathlib import Path

import numpy as np
import numpy.typing as npt

from predictor.adapt import SpeakerAdapter
from predictor.extract import Extraction
from predictor.model import Model, load_model
from schemas import ENVELOPE_RATE_HZ, Analysis, Magnitudes, SentenceAnalysis, VisemeTrack
from schemas.messages import MAX_VISEME_FRAMES, VISEME_RATE_HZ

#: The shipped model's file stem inside the package.
DEFAULT_MODEL_STEM = "default_model"


def default_model_path() -> Path:
    """Path stem of the shipped model (``predictor/data/default_model.npz`` + ``.json``)."""
    return Path(str(resources.files("predictor") / "data" / DEFAULT_MODEL_STEM))


@functools.cache
def load_default_model() -> Model:
    """The shipped model (loaded once per process).

    Raises:
        ModelFileError: the package data is missing or damaged.
    """
    return load_model(default_model_path())


def new_adapter(model: Model | None = None) -> SpeakerAdapter:
    """An empty :class:`SpeakerAdapter` in the feature order and warm-up of ``model``."""
    m = model or load_default_model()
    return SpeakerAdapter(m.feature_names, warmup=m.warmup or 10.0)


def model_inputs(extraction: Extraction, model: Model) -> npt.NDArray[np.float64]:
    """The extraction's columns in the model's feature order.

    Raises:
        ValueError: the extraction lacks a feature the model reads (extract with the
            ``extended`` set, which contains every set).
    """
    names = extraction.feature_names
    index = {n: i for i, n in enumerate(names)}
    missing = [n for n in model.feature_names if n not in index]
    if missing:
        raise ValueError(
            f"feature set {extraction.feature_set!r} lacks {missing[:3]} needed by model {model.id}"
        )
    return extraction.features[:, [index[n] for n in model.feature_names]]


def predict_rows(
    rows: npt.NDArray[np.float64],
    model: Model,
    *,
    speaker: str | None = None,
    adapter: SpeakerAdapter | None = None,
) -> npt.NDArray[np.float64]:
    """Magnitudes ``(n, 5)`` of model-input rows, adapting to ``speaker`` when given an adapter.

    The adapter is updated with ``rows`` first, so a sentence counts towards its own speaker's
    statistics; a model with ``output_adaptation`` then re-centres the magnitudes on the
    speaker's running output mean (:meth:`SpeakerAdapter.adapt_outputs`); last, the model's
    calibration table maps them (:mod:`predictor.calibration`).
    """
    return predict_rows_with_confidence(rows, model, speaker=speaker, adapter=adapter)[0]


def predict_rows_with_confidence(
    rows: npt.NDArray[np.float64],
    model: Model,
    *,
    speaker: str | None = None,
    adapter: SpeakerAdapter | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64] | None]:
    """:func:`predict_rows` and each row's confidence 0..1 (``None`` for a model without one)."""
    if adapter is not None and tuple(adapter.feature_names) != model.feature_names:
        raise ValueError("the adapter keeps statistics of other features than the model reads")
    prior_mean, prior_var = model.arrays["prior_mean"], model.arrays["prior_var"]
    if adapter is not None and speaker is not None:
        adapter.update(speaker, rows)
    if not model.speaker_normalised:
        magnitudes, density = model.predict_with_density(model.standardise(rows))
        return model.calibrate(magnitudes), model.confidence(density)
    if adapter is not None and speaker is not None:
        z = adapter.normalise(speaker, rows, prior_mean, prior_var)
    else:  # no adaptation: the population prior alone (the adapter's state before any sentence)
        z = (rows - prior_mean) / np.sqrt(np.maximum(prior_var, 1e-12))
    magnitudes, density = model.predict_with_density(model.standardise(z))
    if model.output_adaptation and adapter is not None and speaker is not None:
        magnitudes = adapter.adapt_outputs(speaker, magnitudes, model.arrays["output_prior"])
    return model.calibrate(magnitudes), model.confidence(density)


def predict(
    extraction: Extraction,
    *,
    agent: str,
    utterance: str,
    model: Model | None = None,
    adapter: SpeakerAdapter | None = None,
) -> Analysis:
    """Per-sentence magnitudes of one utterance as a :class:`schemas.Analysis`.

    Args:
        extraction: from :func:`predictor.extract_audio` / :func:`predictor.extract_samples`.
        agent: the speaking agent; also the speaker the adapter keeps statistics for.
        utterance: utterance id.
        model: defaults to :func:`load_default_model`.
        adapter: per-speaker statistics; updated with this utterance's sentences.

    Returns:
        The analysis; with ``no_speech`` it has no sentences (the face stays neutral).
    """
    m = model or load_default_model()
    sentences: tuple[SentenceAnalysis, ...] = ()
    if not extraction.no_speech and len(extraction.spans):
        mags, conf = predict_rows_with_confidence(
            model_inputs(extraction, m), m, speaker=agent, adapter=adapter
        )
        confidences = [None] * len(mags) if conf is None else [float(c) for c in conf]
        sentences = tuple(
            SentenceAnalysis(
                i, float(a), float(b), Magnitudes.from_sequence(row.tolist()), confidence=c
            )
            for i, ((a, b), row, c) in enumerate(
                zip(extraction.spans, mags, confidences, strict=True)
            )
        )
    return Analysis(
        agent=agent,
        utterance=utterance,
        duration=float(extraction.duration),
        sentences=sentences,
        envelope_rate=ENVELOPE_RATE_HZ,
        envelope_db=tuple(float(v) for v in extraction.envelope_db),
        model=m.id,
        no_speech=not sentences,
        visemes=None if extraction.visemes is None else quantised_visemes(extraction.visemes),
    )


def quantised_visemes(weights: npt.NDArray[np.float64]) -> VisemeTrack:
    """The 100 Hz viseme weights ``(frames, 15)`` as the analysis message carries them (one
    byte per weight); a track longer than the message allows keeps its first frames."""
    return VisemeTrack(VISEME_RATE_HZ, quantised_viseme_bytes(weights[:MAX_VISEME_FRAMES]))


def quantised_viseme_bytes(weights: npt.ArrayLike) -> bytes:
    """Viseme weight frames ``(frames, 15)`` as bytes, ``round(255 * w)`` each (clipped to 0..1,
    NaN as 0): the quantisation of :class:`schemas.VisemeTrack`, also for streamed frames."""
    frames = np.nan_to_num(np.asarray(weights, np.float64))
    return np.rint(np.clip(frames, 0.0, 1.0) * 255.0).astype(np.uint8).tobytes()
