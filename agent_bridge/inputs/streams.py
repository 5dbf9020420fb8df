"""Assembly of streamed utterances (``start`` → ``pcm/{seq}`` … → ``end``); pure, no clock.

Rules this file keeps:

- chunks must arrive in order, ``seq`` = 0, 1, 2, …: MQTT keeps publish order on one connection
  and QoS 1 redelivers duplicates, so an exact repeat of the previous chunk is ignored and any
  other jump is a ``stream_gap``;
- ``end`` carries the chunk count; fewer chunks received is a ``stream_gap``;
- ``end`` or a chunk without ``start``, and a second ``start`` for an open stream, are
  ``stream_protocol`` errors;
- every stream is bounded (bytes), and so is the number of open streams per agent and in total:
  the input that would exceed a bound is rejected (``too_large`` / ``overloaded``) and reported;
- a stream that failed is remembered (bounded, oldest forgotten first), so the rest of its chunks
  and its ``end`` are dropped quietly: one rejected input, one error event;
- time is an argument (``now``, seconds on any monotonic clock), so idle streams can be swept by
  the shell.
"""

from __future__ import annotations

import struct
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from agent_bridge.errors import InputRejected
from schemas import UtteranceEnd, UtteranceStart

#: Failed streams remembered so their trailing chunks do not produce more error events.
DEAD_STREAMS_REMEMBERED = 1024

StreamKey = tuple[str, str]


@dataclass
class _Stream:
    start: UtteranceStart
    opened: float
    touched: float
    pcm: bytearray = field(default_factory=bytearray)
    chunks: int = 0
    last: bytes = b""

    @property
    def frames(self) -> int:
        """Whole sample frames (one sample of every channel) received."""
        return len(self.pcm) // (2 * self.start.channels)


@dataclass(frozen=True)
class AssembledStream:
    """A complete streamed utterance, ready for analysis.

    Attributes:
        agent: agent id.
        utterance: utterance id.
        samples: mono float32 samples in -1..1 (stereo is averaged).
        sample_rate: Hz.
        spans: sentence spans from ``start`` (seconds), or ``None``.
        pcm: the raw interleaved s16le bytes (for the audio cache).
        channels: channel count of ``pcm``.
    """

    agent: str
    utterance: str
    samples: npt.NDArray[np.float32]
    sample_rate: int
    spans: tuple[tuple[float, float], ...] | None
    pcm: bytes
    channels: int


def s16le_to_mono(pcm: bytes, channels: int) -> npt.NDArray[np.float32]:
    """Interleaved signed 16-bit little-endian PCM to mono float32 in -1..1.

    A trailing partial frame (fewer bytes than one sample of every channel) is dropped.
    """
    frame = 2 * channels
    usable = len(pcm) - len(pcm) % frame
    ints = np.frombuffer(pcm[:usable], dtype="<i2").astype(np.float32) / 32768.0
    if channels > 1:
        ints = ints.reshape(-1, channels).mean(axis=1, dtype=np.float32)
    return ints


def pcm_to_wav(pcm: bytes, sample_rate: int, channels: int) -> bytes:
    """Wrap s16le PCM in a canonical 44-byte RIFF/WAVE header (format 1, 16 bits)."""
    usable = len(pcm) - len(pcm) % (2 * channels)
    data = pcm[:usable]
    header = struct.pack(
        "<4sI4s4sIHHIIHH4sI",
        b"RIFF",
        36 + len(data),
        b"WAVE",
        b"fmt ",
        16,
        1,
        channels,
        sample_rate,
        sample_rate * channels * 2,
        channels * 2,
        16,
        b"data",
        len(data),
    )
    return header + data


class StreamAssembler:
    """Open streams keyed by (agent, utterance), with bounds.

    Args:
        max_bytes: largest stream (PCM bytes).
        max_per_agent: open streams per agent.
        max_total: open streams in all.
    """

    def __init__(self, *, max_bytes: int, max_per_agent: int, max_total: int) -> None:
        self.max_bytes = max_bytes
        self.max_per_agent = max_per_agent
        self.max_total = max_total
        self._open: dict[StreamKey, _Stream] = {}
        self._dead: OrderedDict[StreamKey, None] = OrderedDict()

    def __len__(self) -> int:
        return len(self._open)

    def state(self, agent: str, utterance: str) -> str:
        """``open``, ``dead`` (rejected, its rest is dropped quietly) or ``none``."""
        key = (agent, utterance)
        if key in self._open:
            return "open"
        return "dead" if key in self._dead else "none"

    def open_for(self, agent: str) -> int:
        """Open streams of ``agent``."""
        return sum(1 for a, _ in self._open if a == agent)

    def drop(self, agent: str, utterance: str) -> None:
        """Drop a stream whose input was rejected elsewhere; its later chunks are ignored."""
        self._kill((agent, utterance))

    def _kill(self, key: StreamKey) -> None:
        self._open.pop(key, None)
        self._dead[key] = None
        self._dead.move_to_end(key)
        while len(self._dead) > DEAD_STREAMS_REMEMBERED:
            self._dead.popitem(last=False)

    def start(self, agent: str, utterance: str, start: UtteranceStart, now: float) -> None:
        """Open a stream.

        Raises:
            InputRejected: a stream of that id is open (``stream_protocol``), or too many are
                open (``overloaded``).
        """
        key = (agent, utterance)
        if key in self._open:
            self._kill(key)
            raise InputRejected(
                "stream_protocol",
                agent,
                utterance,
                "start for a stream that is already open; both dropped",
            )
        if len(self._open) >= self.max_total:
            raise InputRejected(
                "overloaded", agent, utterance, f"{self.max_total} streams are open in all"
            )
        if self.open_for(agent) >= self.max_per_agent:
            raise InputRejected(
                "overloaded",
                agent,
                utterance,
                f"{self.max_per_agent} streams of this agent are open",
            )
        self._dead.pop(key, None)
        self._open[key] = _Stream(start, now, now)

    def chunk(self, agent: str, utterance: str, seq: int, data: bytes, now: float) -> None:
        """Add chunk ``seq``.

        Raises:
            InputRejected: no such stream (``stream_protocol``), a gap (``stream_gap``) or over
                the byte limit (``too_large``); the stream is dropped.
        """
        key = (agent, utterance)
        stream = self._open.get(key)
        if stream is None:
            if key in self._dead:
                return
            self._kill(key)
            raise InputRejected(
                "stream_protocol", agent, utterance, f"pcm chunk {seq} without a start"
            )
        expected = stream.chunks
        if seq == expected - 1 and stream.last == data:
            return  # a QoS 1 redelivery of the chunk we already have
        if seq != expected:
            self._kill(key)
            raise InputRejected(
                "stream_gap",
                agent,
                utterance,
                f"pcm chunk {seq} arrived where chunk {expected} was expected",
            )
        if len(stream.pcm) + len(data) > self.max_bytes:
            self._kill(key)
            raise InputRejected(
                "too_large", agent, utterance, f"stream is over the {self.max_bytes} byte limit"
            )
        stream.pcm += data
        stream.chunks += 1
        stream.last = data
        stream.touched = now

    def heard_s(self, agent: str, utterance: str) -> float:
        """Seconds of audio an open stream holds (0 for a stream that is not open)."""
        stream = self._open.get((agent, utterance))
        return 0.0 if stream is None else stream.frames / stream.start.sample_rate

    def start_of(self, agent: str, utterance: str) -> UtteranceStart | None:
        """The ``start`` message of an open stream."""
        stream = self._open.get((agent, utterance))
        return None if stream is None else stream.start

    def samples_from(
        self, agent: str, utterance: str, from_s: float
    ) -> tuple[npt.NDArray[np.float32], float]:
        """Mono samples of an open stream from ``from_s`` seconds on, and where they start
        (``from_s`` rounded down to a sample frame).

        Raises:
            KeyError: the stream is not open.
        """
        stream = self._open[(agent, utterance)]
        channels = stream.start.channels
        first = min(stream.frames, max(0, int(from_s * stream.start.sample_rate)))
        frame = 2 * channels
        view = memoryview(stream.pcm)[first * frame : stream.frames * frame]
        samples = s16le_to_mono(bytes(view), channels)
        return samples, first / stream.start.sample_rate

    def pcm_from(self, agent: str, utterance: str, first_frame: int) -> tuple[bytes, int]:
        """A copy of an open stream's raw s16le bytes from sample frame ``first_frame`` to its
        last whole frame, and the frame they start at (``first_frame`` clamped to the audio).
        A copy, so it may be read on another thread while more chunks arrive.

        Raises:
            KeyError: the stream is not open.
        """
        stream = self._open[(agent, utterance)]
        first = min(stream.frames, max(0, first_frame))
        frame = 2 * stream.start.channels
        return bytes(memoryview(stream.pcm)[first * frame : stream.frames * frame]), first

    def end(self, agent: str, utterance: str, end: UtteranceEnd) -> AssembledStream | None:
        """Close a stream and return its audio, or ``None`` for a stream already rejected.

        Raises:
            InputRejected: no such stream (``stream_protocol``), chunks missing (``stream_gap``)
                or no audio (``bad_audio``).
        """
        key = (agent, utterance)
        stream = self._open.get(key)
        if stream is None:
            if key in self._dead:
                # Already reported; forget it so the id can be reused.
                self._dead.pop(key, None)
                return None
            self._kill(key)
            raise InputRejected("stream_protocol", agent, utterance, "end without a start")
        self._open.pop(key)
        got = stream.chunks
        if got != end.chunks:
            self._kill(key)
            raise InputRejected(
                "stream_gap", agent, utterance, f"end says {end.chunks} chunks, {got} arrived"
            )
        pcm = bytes(stream.pcm)
        channels = stream.start.channels
        if len(pcm) < 2 * channels:
            raise InputRejected("bad_audio", agent, utterance, "stream holds no audio")
        return AssembledStream(
            agent,
            utterance,
            s16le_to_mono(pcm, channels),
            stream.start.sample_rate,
            stream.start.sentences,
            pcm,
            channels,
        )

    def expire(self, now: float, idle_s: float) -> list[InputRejected]:
        """Drop streams with no chunk for ``idle_s``; one ``timeout`` rejection each."""
        stale = [k for k, s in self._open.items() if now - s.touched > idle_s]
        out = []
        for key in stale:
            self._kill(key)
            out.append(
                InputRejected(
                    "timeout", key[0], key[1], f"stream had no chunk for {idle_s:g} s; dropped"
                )
            )
        return out

    def abandon_all(self) -> list[StreamKey]:
        """Drop every open stream (shutdown); returns their keys."""
        keys = list(self._open)
        self._open.clear()
        return keys
