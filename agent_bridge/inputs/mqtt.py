"""MQTT input: from (topic, payload) to what the bridge should do; pure, no I/O, time passed in.

:meth:`InputRouter.route` returns one action, ``None`` for a topic that is not ours, or raises
:class:`~agent_bridge.errors.InputRejected` for input the bridge will not use. The MQTT shell
turns each rejection into exactly one error event; an action becomes analysis work, a playback
re-timing or an animation.
"""

from __future__ import annotations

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


Action = AnalyzeWav | AnalyzeSamples | StreamGrew | PlaybackAt | AnalysisArrived


class InputRouter:
    """Validates input messages and keeps the open streams.

    Args:
        topics: the topic builder (prefix).
        assembler: open streams.
        max_wav_bytes: largest whole-WAV payload.
    """

    def __init__(self, topics: Topics, assembler: StreamAssembler, *, max_wav_bytes: int) -> None:
        self.topics = topics
        self.assembler = assembler
        self.max_wav_bytes = max_wav_bytes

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
            self.assembler.start(agent, utterance, start, now)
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
