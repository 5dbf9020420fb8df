"""MQTT input: from (topic, payload) to what the bridge should do; pure, no I/O, time passed in.

:meth:`InputRouter.route` returns one action, ``None`` for a topic that is not ours, or raises
:class:`~agent_bridge.errors.InputRejected` for input the bridge will not use. The MQTT shell
turns each rejection into exactly one error event; an action becomes analysis work, a playback
re-timing or an animation.

Duplicates: MQTT QoS 1 delivers at least once, so after a reconnect or a broker restart an
utterance can arrive again. :class:`RecentUtterances` remembers each utterance id from the moment
its audio is taken (a WAV, or a stream's ``start``) until ``window_s`` after it was analysed, and
the router answers a repeat within that window with :class:`Duplicate` (the shell counts it and
does nothing else). An utterance that was rejected is forgotten at once, so a sender may retry it.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from agent_bridge.errors import InputRejected
from agent_bridge.inputs.streams import StreamAssembler, pcm_to_wav
from schemas import (
    Analysis,
    PcmChunk,
    Playback,
    SchemaError,
    Topics,
    UtteranceEnd,
    UtteranceStart,
    WavUtterance,
)


@dataclass(frozen=True)
class AnalyzeWav:
    """A whole WAV utterance to analyse."""

    agent: str
    utterance: str
    wav: bytes
    duration: float
    hermes: bool = False


@dataclass(frozen=True)
class AnalyzeSamples:
    """An assembled stream to analyse; ``wav`` is the same audio for the audio cache."""

    agent: str
    utterance: str
    samples: npt.NDArray[np.float32]
    sample_rate: int
    spans: tuple[tuple[float, float], ...] | None
    wav: bytes

    @property
    def duration(self) -> float:
        return len(self.samples) / self.sample_rate


@dataclass(frozen=True)
class StreamGrew:
    """A chunk was added to an open stream (its sentences may be ready for a look)."""

    agent: str
    utterance: str


@dataclass(frozen=True)
class PlaybackAt:
    """The agent started playing an utterance at ``started_at`` (seconds since the epoch)."""

    agent: str
    utterance: str
    started_at: float


@dataclass(frozen=True)
class AnalysisArrived:
    """An analysis published by a bridge (this one or another)."""

    analysis: Analysis


@dataclass(frozen=True)
class Duplicate:
    """Audio of an utterance already taken or analysed within the duplicate window (a QoS 1
    redelivery, or a sender's repeat): nothing to do but count it."""

    agent: str
    utterance: str


Action = AnalyzeWav | AnalyzeSamples | StreamGrew | PlaybackAt | AnalysisArrived | Duplicate

UtteranceKey = tuple[str, str]


class RecentUtterances:
    """Utterance ids taken for analysis (in flight) or analysed recently; pure, time passed in.

    Bounded both ways: an analysed id is forgotten ``window_s`` seconds after :meth:`done`, and
    past ``limit`` ids the oldest is forgotten first (counted in :attr:`forgotten_early`), so a
    redelivery older than that would be analysed again. In-flight ids count towards the limit.

    Args:
        window_s: how long an analysed id is remembered, seconds.
        limit: ids remembered at most.
    """

    def __init__(self, *, window_s: float, limit: int) -> None:
        self.window_s = window_s
        self.limit = limit
        #: key -> expiry time (``inf`` while in flight), oldest first.
        self._ids: OrderedDict[UtteranceKey, float] = OrderedDict()
        self.forgotten_early = 0

    def __len__(self) -> int:
        return len(self._ids)

    def seen(self, key: UtteranceKey, now: float) -> bool:
        """Whether ``key`` is in flight or was analysed less than ``window_s`` ago."""
        until = self._ids.get(key)
        if until is None:
            return False
        if until <= now:
            del self._ids[key]
            return False
        return True

    def in_flight(self, key: UtteranceKey) -> bool:
        """Whether ``key`` was claimed and is neither done nor released."""
        return self._ids.get(key) == float("inf")

    def claim(self, key: UtteranceKey, now: float) -> None:
        """``key``'s audio is taken: in flight until :meth:`done` or :meth:`release`."""
        self._ids[key] = float("inf")
        self._ids.move_to_end(key)
        self._trim(now)

    def done(self, key: UtteranceKey, now: float) -> None:
        """``key`` was analysed and published: remember it for ``window_s`` more."""
        self._ids[key] = now + self.window_s
        self._ids.move_to_end(key)
        self._trim(now)

    def release(self, key: UtteranceKey) -> None:
        """``key`` was rejected (or handed back): forget it, so a retry is taken."""
        self._ids.pop(key, None)

    def _trim(self, now: float) -> None:
        # Expired ids go first; ``done`` moves a key to the end, so expiries are nearly ordered
        # and this stops at the first live one.
        while self._ids:
            key, until = next(iter(self._ids.items()))
            if until > now:
                break
            del self._ids[key]
        while len(self._ids) > self.limit:
            self._ids.popitem(last=False)
            self.forgotten_early += 1


class InputRouter:
    """Validates input messages and keeps the open streams.

    Args:
        topics: the topic builder (prefix).
        assembler: open streams.
        max_wav_bytes: largest whole-WAV payload.
        recent: utterance ids in flight or analysed lately (duplicates are dropped); by
            default one hour and 10,000 ids.
    """

    def __init__(
        self,
        topics: Topics,
        assembler: StreamAssembler,
        *,
        max_wav_bytes: int,
        recent: RecentUtterances | None = None,
    ) -> None:
        self.topics = topics
        self.assembler = assembler
        self.max_wav_bytes = max_wav_bytes
        self.recent = (
            recent if recent is not None else RecentUtterances(window_s=3600.0, limit=10_000)
        )

    def route(self, topic: str, payload: bytes, now: float) -> Action | None:
        """Decide what ``payload`` on ``topic`` means.

        Args:
            topic: the MQTT topic.
            payload: the message bytes (untrusted).
            now: the shell's monotonic clock, seconds (stream idle bookkeeping).

        Returns:
            the action, or ``None`` when the topic is not an emomorph input (ignored) or the
            input belongs to a stream already rejected.

        Raises:
            InputRejected: the input is invalid; publish its event.
        """
        try:
            return self._route(topic, payload, now)
        except InputRejected as exc:
            if exc.agent is not None and exc.utterance is not None:
                self.recent.release((exc.agent, exc.utterance))  # a retry will be taken
            raise

    def _route(self, topic: str, payload: bytes, now: float) -> Action | None:
        if self.topics.is_analysis(topic):
            try:
                analysis = Analysis.decode(payload)
            except SchemaError as exc:
                agent, _ = self.topics.raw_ids(topic)
                raise InputRejected("bad_payload", agent, None, f"analysis: {exc}") from None
            return AnalysisArrived(analysis)
        try:
            match = self.topics.parse(topic)
        except SchemaError as exc:
            agent, utterance = self.topics.raw_ids(topic)
            raise InputRejected("bad_topic", agent, utterance, f"topic {exc}") from None
        if match is None:
            return None
        agent, utterance = match.agent, match.utterance
        key = (agent, utterance)
        # Audio of an utterance taken or analysed within the window is a repeat, except the
        # messages of a stream being received (its start claimed the id; the assembler knows
        # its own repeats).
        receiving = self.assembler.state(agent, utterance) == "open"
        if (
            match.kind != "playback"
            and (match.kind == "wav" or not receiving)
            and self.recent.seen(key, now)
        ):
            return Duplicate(agent, utterance)
        if match.kind == "wav":
            if len(payload) > self.max_wav_bytes:
                raise InputRejected(
                    "too_large",
                    agent,
                    utterance,
                    f"WAV is {len(payload)} bytes, over the {self.max_wav_bytes} byte limit",
                )
            try:
                wav = WavUtterance.decode(agent, utterance, payload, limit=self.max_wav_bytes)
            except SchemaError as exc:
                raise InputRejected("bad_audio", agent, utterance, str(exc)) from None
            if wav.header.data_bytes == 0:
                raise InputRejected("bad_audio", agent, utterance, "WAV holds no samples")
            self.recent.claim(key, now)
            return AnalyzeWav(agent, utterance, wav.wav, wav.header.duration, match.hermes)
        if match.kind == "playback":
            try:
                playback = Playback.decode(payload)
            except SchemaError as exc:
                raise InputRejected("bad_payload", agent, utterance, f"playback: {exc}") from None
            return PlaybackAt(agent, utterance, playback.started_at)
        if match.kind == "start":
            try:
                start = UtteranceStart.decode(payload)
            except SchemaError as exc:
                self.assembler.drop(agent, utterance)
                raise InputRejected("bad_payload", agent, utterance, f"start: {exc}") from None
            if receiving and self.assembler.start_of(agent, utterance) == start:
                return Duplicate(agent, utterance)  # the same start again (QoS 1 redelivery)
            self.assembler.start(agent, utterance, start, now)
            self.recent.claim(key, now)
            return None
        if match.kind == "pcm":
            seq = match.seq if match.seq is not None else -1
            try:
                chunk = PcmChunk.decode(agent, utterance, seq, payload)
            except SchemaError as exc:
                state = self.assembler.state(agent, utterance)
                self.assembler.drop(agent, utterance)
                if state == "dead":
                    return None
                if state == "none":
                    raise InputRejected(
                        "stream_protocol", agent, utterance, f"pcm chunk {seq} without a start"
                    ) from None
                raise InputRejected("too_large", agent, utterance, str(exc)) from None
            self.assembler.chunk(agent, utterance, chunk.seq, chunk.data, now)
            if self.assembler.state(agent, utterance) != "open":
                return None
            return StreamGrew(agent, utterance)
        # end
        try:
            end = UtteranceEnd.decode(payload)
        except SchemaError as exc:
            self.assembler.drop(agent, utterance)
            raise InputRejected("bad_payload", agent, utterance, f"end: {exc}") from None
        stream = self.assembler.end(agent, utterance, end)
        if stream is None:
            return None
        return AnalyzeSamples(
            agent,
            utterance,
            stream.samples,
            stream.sample_rate,
            stream.spans,
            pcm_to_wav(stream.pcm, stream.sample_rate, stream.channels),
        )
