"""What a layer is: the one small interface between the engine and a part of the face.

The engine (:mod:`agent_bridge.animation.engine`) keeps the *timeline*: which utterances are
shown, from when and until when, with what each one says (sentence spans and magnitudes, the
voice envelope, how much of a stream is known). A *layer* turns the timeline into some channels
(and pose parts) at any time ``t``:

- :meth:`Layer.layout` is called whenever the timeline changed (a feed, a re-time, a stream
  extended, a prune); the layer precomputes what it needs;
- :meth:`Layer.sample` writes the layer's channels for time ``t`` into a :class:`FaceDraft`, which
  already holds what the layers before it wrote (precedence: the order of the engine's layers);
- :meth:`Layer.carry` gives the state a laid-out utterance takes over at its handover, which the
  engine keeps when the utterances before it are dropped, so later answers do not change;
- :meth:`Layer.rest_time` says from when the laid-out utterances no longer change the layer's
  output: its channels stay at rest from then, or, for a living layer, it goes on with idle
  motion alone (the engine frees all utterances only past every layer's rest time).

Utterance times (``spans``, ``known``, ``end``) are seconds from the utterance's start; timeline
times (``starts``, ``t``) are on the caller's clock. A layer never reads a clock, never does I/O
and keeps no per-frame state, so ``sample`` is a pure function of the last ``layout`` and ``t``.
Randomness, where a layer wants it, is seeded from the agent and time only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

from schemas.channels import CHANNEL_INDEX, Quat


@dataclass(eq=False)
class Streamed:
    """What arrived of a streamed utterance, piece by piece (utterance times).

    Attributes:
        rate: envelope samples per second.
        steps: per extension that carried envelope samples: (known, those samples in dB).
        count: envelope samples received.
        last_known: the latest time anything of it became known.
        finished_at: when the final analysis became known (``None`` until then or when it
            was abandoned instead).
        cache: per layer name, what that layer derived from the steps so far (append-only).
        viseme_rate: viseme frames per second.
        viseme_steps: per extension that carried viseme frames: (known, those frames, each 15
            weights in :data:`schemas.VISEMES` order).
        viseme_count: viseme frames received.
    """

    rate: float
    steps: list[tuple[float, tuple[float, ...]]] = field(default_factory=list)
    count: int = 0
    viseme_rate: float = 100.0
    viseme_steps: list[tuple[float, tuple[tuple[float, ...], ...]]] = field(default_factory=list)
    viseme_count: int = 0
    last_known: float = -math.inf
    finished_at: float | None = None
    cache: dict[str, object] = field(default_factory=dict)


@dataclass(eq=False)
class Carry:
    """State an utterance took over from predecessors that were dropped or pruned.

    Attributes:
        not_before: its effective start (it never moves earlier, in queue mode).
        states: per layer name, what :meth:`Layer.carry` gave for its handover.
    """

    not_before: float
    states: dict[str, object]


@dataclass(eq=False)
class Utterance:
    """One utterance as the engine holds it.

    Attributes:
        utterance: its id.
        start: playback start, caller's clock (as fed; the timeline may lay it later).
        spans: sentence (start, end), utterance time, in time order.
        magnitudes: per sentence, the five emotions.
        end: end of its audio or of its last sentence, utterance time.
        envelope_db: the final analysis's voice envelope (empty for an open stream).
        envelope_rate: envelope samples per second.
        known: per sentence, the utterance time from which it is known (empty: always known).
        open: a stream that has not finished (never at rest, no end event).
        finished: utterance time the stream finished or was abandoned; ``-inf`` for a feed.
        confidences: per sentence, the predictor's confidence (``None``: not given).
        streamed: for a stream, what arrived piece by piece (kept through its finish).
        carry: what it took over from dropped predecessors.
        cache: per layer name, what that layer derived from this record.
        visemes: the analysis's viseme track, one tuple of 15 weights per frame
            (:data:`schemas.VISEMES` order; empty when the analysis carries none).
        viseme_rate: viseme frames per second.
    """

    utterance: str
    start: float
    spans: tuple[tuple[float, float], ...]
    magnitudes: tuple[tuple[float, float, float, float, float], ...]
    end: float
    envelope_db: tuple[float, ...]
    envelope_rate: float
    known: tuple[float, ...] = ()
    open: bool = False
    finished: float = -math.inf
    confidences: tuple[float | None, ...] = ()
    streamed: Streamed | None = None
    carry: Carry | None = None
    cache: dict[str, object] = field(default_factory=dict)
    visemes: tuple[tuple[float, ...], ...] = ()
    viseme_rate: float = 100.0

    @property
    def closed(self) -> float:
        """Utterance time from which nothing more of it can become known: its finish, or a
        sentence known later than the finish was stamped (a caller may stamp a finish earlier
        than an extension it gave before). Its end and talking gate come no earlier."""
        return max(self.finished, max(self.known, default=-math.inf))

    def carried(self, layer: str) -> object | None:
        """What this utterance took over for ``layer``, or ``None``."""
        return None if self.carry is None else self.carry.states.get(layer)


@dataclass(eq=False)
class Timeline:
    """The held utterances laid out on the caller's clock.

    Attributes:
        utts: the laid-out utterances in order (an utterance queued behind an open stream is
            not laid out until that one finishes).
        starts: effective start of each.
        bounds: the next one's start (``inf`` for the last): each is shown in [start, bound).
        waiting: something is queued behind an open stream.
        seed: the engine's seed (its agent's), for layers that draw random numbers.
    """

    utts: list[Utterance]
    starts: list[float]
    bounds: list[float]
    waiting: bool = False
    seed: int = 0


class FaceDraft:
    """The face being composed for one instant: channel values, the talking gate and the pose.

    Layers write the channels they own and may read those of the layers before them.
    """

    __slots__ = ("eyes", "gate", "head", "values")

    def __init__(self, n_channels: int) -> None:
        self.values = [0.0] * n_channels
        #: The talking gate, 0..1 (the mouth-region limit follows it).
        self.gate = 0.0
        self.head: Quat | None = None
        self.eyes: Quat | None = None

    def __getitem__(self, name: str) -> float:
        return self.values[CHANNEL_INDEX[name]]

    def __setitem__(self, name: str, value: float) -> None:
        self.values[CHANNEL_INDEX[name]] = 1.0 if value > 1.0 else (value if value > 0.0 else 0.0)


class Layer(Protocol):
    """A part of the face (see the module docstring for the contract)."""

    #: Unique name (the key of its carried state and of its settings).
    name: str
    #: Names of the channels it writes (each declared in :mod:`schemas.channels`).
    channels: tuple[str, ...]
    #: Whether it moves the face with nothing shown (idle motion): then it is sampled always.
    living: bool

    def layout(self, timeline: Timeline) -> None:
        """The timeline changed: precompute what :meth:`sample` needs."""

    def sample(self, t: float, shown: int, face: FaceDraft) -> None:
        """Write this layer's channels for time ``t``; ``shown`` is the index of the utterance
        shown at ``t`` in the last timeline (``-1`` before the first)."""

    def carry(self, index: int) -> object:
        """The state utterance ``index`` of the last timeline takes over at its handover."""

    def rest_time(self) -> float:
        """Caller's time from which the laid-out utterances no longer change this layer's output
        (``-inf``: already): its channels are 0 then, or a living layer's idle motion alone."""
