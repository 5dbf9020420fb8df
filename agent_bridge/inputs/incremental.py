"""Incremental analysis of a streamed utterance: where one open stream stands; pure, no clock.

While a stream's PCM arrives, the shell asks :meth:`StreamProgress.next_look` whether enough new
audio was heard for another look; a look (``predictor.scan_stream`` in a worker) analyses the
sentences that closed since the last one (a pause of ``MIN_PAUSE_S`` or a later sentence follows
them, or, with spans given in ``start``, their end was heard) and the shell publishes each as it
is ready. When ``end`` arrives only the trailing sentence and the voice envelope remain
(``predictor.finish_stream``); :meth:`StreamProgress.analysis` joins everything into the one
:class:`schemas.Analysis` a whole-WAV utterance would get.

Rules this file keeps:

- at most one look per stream is in flight, so sentences close and are numbered in time order
  and the speaker adapter sees them in that order;
- looks end at fixed points of the audio, every :data:`LOOK_EVERY_S` once the open part holds
  :data:`MIN_LOOK_S`, and each sees the audio up to its point only, however much more has
  arrived: sentences then close at the same points with the same loudest-frame reference, so a
  stream's analysis does not depend on how fast the chunks came or how busy the workers were
  (a look that sees further judges pauses against a louder reference and moves edges); and the
  cost is bounded per second of audio;
- the samples of a look start at the end of the last closed sentence (with given spans, a margin
  earlier), so no audio is analysed twice except the open sentence;
- the open sentence is analysed ahead once a short silence follows it (``predictor.Ahead``),
  and the look that closes it, or the end, reuses that when the sentence is unchanged: the end of
  a stream then waits only for the envelope.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from predictor.api import quantised_visemes
from schemas import ENVELOPE_RATE_HZ, Analysis, SentenceAnalysis

if TYPE_CHECKING:
    from predictor import Ahead, Extraction, StreamScan

#: New audio between two looks at one stream, seconds. A sentence closes at most this long after
#: its closing pause was heard; each look costs a few milliseconds of a worker.
LOOK_EVERY_S = 0.1
#: Open audio a look needs, seconds: under this no sentence plus its closing pause fits.
MIN_LOOK_S = 0.3
#: Audio kept before a given span's start, seconds (``predictor.extract.ANALYSIS_MARGIN_S``).
SPAN_MARGIN_S = 0.05


@dataclass(frozen=True)
class Look:
    """One look at a stream, to run in a worker.

    Attributes:
        agent: agent id.
        utterance: utterance id.
        samples: mono float32 samples from ``offset_s`` on (or the whole utterance when
            ``final``).
        sample_rate: Hz.
        offset_s: where ``samples`` start in the utterance, seconds.
        after_s: sentences starting before this were analysed already, seconds.
        peak_db: loudest intensity frame so far (``predictor.StreamScan.peak_db``).
        peak_amplitude: loudest sample of the sentences so far.
        spans: sentence spans given in ``start``, or ``None`` (pauses split sentences).
        final: the stream has ended; ``samples`` is the whole utterance.
        ahead: the open sentence the previous look analysed ahead (``predictor.Ahead``).
    """

    agent: str
    utterance: str
    samples: npt.NDArray[np.float32]
    sample_rate: int
    offset_s: float
    after_s: float
    peak_db: float
    peak_amplitude: float
    spans: tuple[tuple[float, float], ...] | None
    final: bool = False
    ahead: Ahead | None = None


@dataclass
class StreamProgress:
    """The incremental analysis of one open stream.

    Args:
        agent: agent id.
        utterance: utterance id.
        sample_rate: Hz of the stream.
        spans: spans given in ``start``, or ``None``.

    Attributes:
        sentences: the sentences analysed so far, numbered from 0 in time order.
        looking: a look is in flight (call :meth:`took` or :meth:`look_failed` when it is done).
        looked_at_s: where the last finished look ended, seconds.
        look_end_s: where the look in flight ends, seconds.
    """

    agent: str
    utterance: str
    sample_rate: int
    spans: tuple[tuple[float, float], ...] | None = None
    sentences: list[SentenceAnalysis] = field(default_factory=list)
    looking: bool = False
    resume_s: float = 0.0
    peak_db: float = -math.inf
    peak_amplitude: float = 0.0
    looked_at_s: float = 0.0
    look_end_s: float = 0.0
    ahead: Ahead | None = None

    def look_from_s(self) -> float:
        """Where the samples of the next look start in the utterance, seconds."""
        if self.spans is None:
            return self.resume_s
        return max(0.0, self.resume_s - SPAN_MARGIN_S)

    def look_at_s(self) -> float:
        """Where the next look ends in the utterance, seconds: a point of the audio alone."""
        return max(self.looked_at_s + LOOK_EVERY_S, self.look_from_s() + MIN_LOOK_S)

    def wants_look(self, heard_s: float) -> bool:
        """Whether a look is due now that ``heard_s`` seconds of audio have arrived."""
        return not self.looking and heard_s >= self.look_at_s() - 1e-9

    def next_look(self, samples: npt.NDArray[np.float32], offset_s: float) -> Look:
        """The look to run on ``samples`` (from ``offset_s``, see :meth:`look_from_s`; those
        past :meth:`look_at_s` are left out); marks the stream as looking until :meth:`took`
        or :meth:`look_failed` (which leaves the same look due again)."""
        end_s = self.look_at_s()
        self.looking = True
        self.look_end_s = end_s
        return Look(
            self.agent,
            self.utterance,
            samples[: max(0, round((end_s - offset_s) * self.sample_rate))],
            self.sample_rate,
            offset_s,
            self.resume_s,
            self.peak_db,
            self.peak_amplitude,
            self.spans,
            ahead=self.ahead,
        )

    def final_look(self, samples: npt.NDArray[np.float32]) -> Look:
        """The last look, on the whole utterance ``samples``, once the stream has ended."""
        self.looking = True
        return Look(
            self.agent,
            self.utterance,
            samples,
            self.sample_rate,
            0.0,
            self.resume_s,
            self.peak_db,
            self.peak_amplitude,
            self.spans,
            final=True,
            ahead=self.ahead,
        )

    def took(
        self, scan: StreamScan, sentences: tuple[SentenceAnalysis, ...]
    ) -> list[SentenceAnalysis]:
        """Record a finished look.

        Args:
            scan: the look's ``predictor.StreamScan``.
            sentences: its sentences' magnitudes (numbered from 0, in time order).

        Returns:
            the new sentences, renumbered after the ones before.
        """
        self.looking = False
        self.looked_at_s = max(self.looked_at_s, self.look_end_s)
        self.resume_s = float(scan.resume_s)
        self.peak_db = float(scan.peak_db)
        self.peak_amplitude = float(scan.peak_amplitude)
        self.ahead = scan.ahead
        first = len(self.sentences)
        new = [dataclasses.replace(s, index=first + i) for i, s in enumerate(sentences)]
        self.sentences.extend(new)
        return new

    def look_failed(self) -> None:
        """A look did not run (the queue was full); the next chunk tries the same look again."""
        self.looking = False

    def analysis(self, extraction: Extraction, model: str) -> Analysis:
        """The utterance's analysis once the final look was :meth:`took`.

        Args:
            extraction: the final look's ``predictor.Extraction`` (duration and envelope of the
                whole utterance).
            model: the model id.
        """
        return Analysis(
            agent=self.agent,
            utterance=self.utterance,
            duration=float(extraction.duration),
            sentences=tuple(self.sentences),
            envelope_rate=ENVELOPE_RATE_HZ,
            envelope_db=tuple(float(v) for v in extraction.envelope_db),
            model=model,
            no_speech=not self.sentences,
            visemes=None if extraction.visemes is None else quantised_visemes(extraction.visemes),
        )
