"""Speaker adaptation: per-speaker online z-normalisation of sentence features.

An agent speaks with one voice for a whole conversation and a user keeps theirs, so the features
that carry emotion are the ones that move *relative to that speaker's habit* (a high F0 is high
for this voice, not for voices in general). :class:`SpeakerAdapter` keeps running statistics per
speaker (Welford's algorithm: count, mean, sum of squared deviations) and normalises each feature
to a z-score against them.

Warm-up: a new speaker has no statistics, so the mean and variance used are shrunk towards the
model's population prior with ``warmup`` pseudo-observations::

    mean = (n * speaker_mean + k * prior_mean) / (n + k)
    var  = (n * speaker_var  + k * prior_var)  / (n + k)

With ``n = 0`` that is the population normalisation (no adaptation); after ``k`` sentences the
speaker's own statistics weigh half, and they dominate as the conversation goes on. Training uses
the same formula with each training speaker's full statistics, so features are on the same scale.

Outputs too (:meth:`SpeakerAdapter.adapt_outputs`, for models with ``output_adaptation``): the
speaker's running mean of predicted magnitudes, shrunk the same way towards the training mean
``m_0``, is moved back onto ``m_0``: ``y' = clip(y - (mean_s - m_0), 0, 1)``. A voice whose
neutral reads slightly "sad" to the model (a low, dark voice) stops reading sad on every sentence.
It assumes what the feature normalisation assumes: over a conversation a speaker's emotions
average out near the population's; a speaker who is, say, happy throughout is shown less happy as
the conversation goes on.

The state is plain data (:meth:`SpeakerAdapter.to_json` / :meth:`SpeakerAdapter.from_json`); the
bridge keeps one adapter and uses the agent id as the speaker.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]

#: Pseudo-observations of the population prior (sentences); RAVDESS actors give 52 sentences each.
DEFAULT_WARMUP = 10
#: Most speakers one adapter tracks; the least recently updated is dropped beyond this.
MAX_SPEAKERS = 10_000
#: Variance floor, so a constant feature cannot divide by zero.
MIN_VARIANCE = 1e-12
STATE_VERSION = 2
#: Adapter state versions :meth:`SpeakerAdapter.from_json` reads (1 has no output statistics).
READABLE_STATE_VERSIONS = (1, 2)


@dataclass
class RunningStats:
    """Welford running statistics of feature vectors.

    Attributes:
        count: observations so far.
        mean: running mean per feature.
        m2: sum of squared deviations from the mean per feature.
    """

    count: int
    mean: FloatArray
    m2: FloatArray

    @classmethod
    def empty(cls, n_features: int) -> RunningStats:
        """No observations."""
        return cls(0, np.zeros(n_features), np.zeros(n_features))

    def update(self, rows: FloatArray) -> None:
        """Add observations, ``(n, n_features)``."""
        for x in np.asarray(rows, np.float64).reshape(-1, len(self.mean)):
            self.count += 1
            delta = x - self.mean
            self.mean = self.mean + delta / self.count
            self.m2 = self.m2 + delta * (x - self.mean)

    @property
    def variance(self) -> FloatArray:
        """Population variance (zero before two observations)."""
        return self.m2 / self.count if self.count > 1 else np.zeros_like(self.mean)


def shrunk_moments(
    stats: RunningStats, prior_mean: FloatArray, prior_var: FloatArray, warmup: float
) -> tuple[FloatArray, FloatArray]:
    """Mean and variance of ``stats`` shrunk towards the prior with ``warmup`` pseudo-counts."""
    n = float(stats.count)
    if n + warmup <= 0:
        return prior_mean, np.maximum(prior_var, MIN_VARIANCE)
    mean = (n * stats.mean + warmup * prior_mean) / (n + warmup)
    var = (n * stats.variance + warmup * prior_var) / (n + warmup)
    return mean, np.maximum(var, MIN_VARIANCE)


@dataclass
class SpeakerAdapter:
    """Running feature statistics per speaker; see the module docstring.

    Attributes:
        feature_names: the feature order the statistics are kept in.
        warmup: pseudo-observations of the population prior.
        speakers: statistics per speaker name, in least-recently-updated-first order.
        outputs: running statistics of each speaker's predicted magnitudes (output adaptation).
    """

    feature_names: tuple[str, ...]
    warmup: float = DEFAULT_WARMUP
    speakers: dict[str, RunningStats] = field(default_factory=dict)
    outputs: dict[str, RunningStats] = field(default_factory=dict)

    def stats(self, speaker: str) -> RunningStats:
        """The statistics of ``speaker`` (empty when unseen; not stored)."""
        return self.speakers.get(speaker) or RunningStats.empty(len(self.feature_names))

    def update(self, speaker: str, rows: FloatArray) -> None:
        """Add sentence feature rows ``(n, n_features)`` of ``speaker``.

        Beyond :data:`MAX_SPEAKERS` the least recently updated speaker is forgotten.
        """
        stats = self.speakers.pop(speaker, None) or RunningStats.empty(len(self.feature_names))
        stats.update(rows)
        self.speakers[speaker] = stats
        while len(self.speakers) > MAX_SPEAKERS:
            dropped = next(iter(self.speakers))
            del self.speakers[dropped]
            self.outputs.pop(dropped, None)

    def adapt_outputs(
        self, speaker: str, magnitudes: FloatArray, output_prior: FloatArray
    ) -> FloatArray:
        """Add predicted ``magnitudes`` ``(n, n_outputs)`` of ``speaker`` to their output
        statistics, then re-centre them (see the module docstring), row by row in order."""
        rows = np.asarray(magnitudes, np.float64)
        prior = np.asarray(output_prior, np.float64)
        out = np.empty_like(rows)
        stats = self.outputs.pop(speaker, None) or RunningStats.empty(rows.shape[1])
        for i, row in enumerate(rows):
            stats.update(row[None, :])
            n = float(stats.count)
            mean = (n * stats.mean + self.warmup * prior) / (n + self.warmup)
            out[i] = row - (mean - prior)
        self.outputs[speaker] = stats
        while len(self.outputs) > MAX_SPEAKERS:
            del self.outputs[next(iter(self.outputs))]
        return np.clip(out, 0.0, 1.0)

    def normalise(
        self, speaker: str, rows: FloatArray, prior_mean: FloatArray, prior_var: FloatArray
    ) -> FloatArray:
        """Z-scores of ``rows`` against the speaker's shrunk statistics."""
        mean, var = shrunk_moments(self.stats(speaker), prior_mean, prior_var, self.warmup)
        return (np.asarray(rows, np.float64) - mean) / np.sqrt(var)

    def reset(self, speaker: str | None = None) -> None:
        """Forget one speaker, or all of them."""
        if speaker is None:
            self.speakers.clear()
            self.outputs.clear()
        else:
            self.speakers.pop(speaker, None)
            self.outputs.pop(speaker, None)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON-ready state."""
        return {
            "version": STATE_VERSION,
            "feature_names": list(self.feature_names),
            "warmup": self.warmup,
            "speakers": {
                name: {"count": s.count, "mean": s.mean.tolist(), "m2": s.m2.tolist()}
                for name, s in self.speakers.items()
            },
            "outputs": {
                name: {"count": s.count, "mean": s.mean.tolist(), "m2": s.m2.tolist()}
                for name, s in self.outputs.items()
            },
        }

    @classmethod
    def from_json(cls, obj: Any) -> SpeakerAdapter:
        """Rebuild from :meth:`to_json` output.

        Raises:
            ValueError: not an adapter state of this version, or inconsistent.
        """
        try:
            if obj["version"] not in READABLE_STATE_VERSIONS:
                raise ValueError(
                    f"adapter state version {obj['version']!r} is not one of "
                    f"{READABLE_STATE_VERSIONS}"
                )
            names = tuple(str(n) for n in obj["feature_names"])
            warmup = float(obj["warmup"])
            speakers = _stats_table(obj["speakers"], len(names), "speaker")
            outputs = _stats_table(obj.get("outputs", {}), None, "outputs of")
        except (KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"not an adapter state ({exc})") from None
        if not math.isfinite(warmup) or warmup < 0:
            raise ValueError("warmup must be a finite number >= 0")
        return cls(names, warmup, speakers, outputs)


def _stats_table(table: Any, width: int | None, what: str) -> dict[str, RunningStats]:
    """Running statistics per name from JSON; ``width`` None: any one width for all."""
    out: dict[str, RunningStats] = {}
    for name, s in table.items():
        mean = np.asarray(s["mean"], np.float64)
        m2 = np.asarray(s["m2"], np.float64)
        count = int(s["count"])
        w = len(mean) if width is None and mean.ndim == 1 else width
        if (
            mean.shape != (w,)
            or m2.shape != (w,)
            or count < 0
            or not (np.isfinite(mean).all() and np.isfinite(m2).all())
        ):
            raise ValueError(f"{what} {name!r}: inconsistent statistics")
        out[str(name)] = RunningStats(count, mean, m2)
    return out
