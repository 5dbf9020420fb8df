"""Message types of the MQTT side: what dialogue systems send and what emomorph publishes.

Each JSON message is a frozen dataclass with a ``type`` tag and a ``version``, ``encode()`` to
UTF-8 JSON bytes and ``decode(payload)`` that validates untrusted bytes and raises only
:class:`~schemas.errors.SchemaError`. Binary payloads (WAV, PCM) have small wrapper types that
check sizes and headers but leave decoding of audio to :mod:`predictor`.

Units: times in seconds (``float``), rates in Hz, sizes in bytes, magnitudes in 0..1.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
import struct
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar, Literal, Self

from schemas import rounding
from schemas._fields import Field, decode_fields, object_schema
from schemas.errors import SchemaError

#: The five emotions, in the order used everywhere (features, model outputs, rigs, frames).
EMOTIONS: tuple[str, ...] = ("happy", "sad", "angry", "afraid", "surprised")

#: The 15 Oculus / Ready Player Me visemes, in the order of every viseme track and channel.
VISEMES: tuple[str, ...] = (
    "sil", "PP", "FF", "TH", "DD", "kk", "CH", "SS", "nn", "RR", "aa", "E", "I", "O", "U"
)  # fmt: skip

#: Largest JSON control message accepted (a security limit: parsed into memory at once).
MAX_JSON_BYTES = 1 << 20
#: Deepest JSON nesting accepted before parsing (guards the recursive parser).
MAX_JSON_DEPTH = 32
#: Largest whole-utterance WAV accepted over MQTT (a security limit; 60 s of 48 kHz stereo 32-bit
#: float is 23 MB).
MAX_WAV_BYTES = 24 << 20
#: Largest streamed PCM chunk.
MAX_PCM_CHUNK_BYTES = 1 << 20
#: Rates accepted for input audio, Hz.
MIN_SAMPLE_RATE = 8000
MAX_SAMPLE_RATE = 48000
#: Analysis of the voice envelope, Hz (the animation engine's mouth input).
ENVELOPE_RATE_HZ = 100.0


_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"')
_BRACKETS = re.compile(r"[\[\]{}]")


def parse_json(payload: bytes | str, *, limit: int = MAX_JSON_BYTES) -> Any:
    """Parse untrusted JSON with size and depth limits.

    Raises:
        SchemaError: too large, not UTF-8, not JSON, too deeply nested, or holding NaN/Infinity.
    """
    if isinstance(payload, bytes | bytearray | memoryview):
        if len(payload) > limit:
            raise SchemaError(f"payload is {len(payload)} bytes, over the {limit} byte limit")
        try:
            text = bytes(payload).decode("utf-8")
        except UnicodeDecodeError:
            raise SchemaError("payload is not UTF-8 text") from None
    else:
        text = payload
        if len(text) > limit:
            raise SchemaError(f"payload is over the {limit} byte limit")
    # Bracket depth before parsing, so hostile nesting cannot reach the recursive decoder.
    # Strings are removed first so brackets inside them do not count.
    depth = 0
    for match in _BRACKETS.finditer(_JSON_STRING.sub('""', text)):
        depth += 1 if match.group() in "[{" else -1
        if depth > MAX_JSON_DEPTH:
            raise SchemaError(f"JSON nested deeper than {MAX_JSON_DEPTH} levels")

    def reject_constant(name: str) -> Any:
        raise SchemaError(f"JSON constant {name} is not allowed")

    try:
        return json.loads(text, parse_constant=reject_constant)
    except SchemaError:
        raise
    except (ValueError, RecursionError) as exc:
        raise SchemaError(f"payload is not JSON: {exc}") from None


def dump_json(obj: Any) -> bytes:
    """Compact, deterministic JSON (sorted keys would reorder ``type`` first; we keep order)."""
    return json.dumps(obj, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode()


class JsonMessage:
    """Base of every JSON message: a type tag, a version, a field table and the codecs.

    Subclasses are frozen dataclasses that set ``TYPE``, ``VERSION``, ``FIELDS`` and ``DOC``;
    fields holding nested messages override :meth:`_to_json` and :meth:`_from_fields`.
    """

    TYPE: ClassVar[str]
    VERSION: ClassVar[int] = 1
    FIELDS: ClassVar[tuple[Field, ...]]
    DOC: ClassVar[str] = ""
    #: Input a producer may send as a bare object: ``type`` and ``version`` are then implied.
    BARE: ClassVar[bool] = False

    @classmethod
    def all_fields(cls) -> tuple[Field, ...]:
        return (
            Field("type", "const", "message type tag", const=cls.TYPE),
            # Optional on input (absent means 1); a newer version than we know is refused.
            Field(
                "version",
                "integer",
                "message schema version",
                minimum=1,
                maximum=cls.VERSION,
                required=False,
            ),
            *cls.FIELDS,
        )

    @classmethod
    def json_schema(cls) -> dict[str, Any]:
        """This message's JSON Schema (draft 2020-12)."""
        schema = object_schema(cls.all_fields())
        schema["title"] = cls.__name__
        schema["description"] = cls.DOC or (cls.__doc__ or "").strip().split("\n")[0]
        return {"$schema": "https://json-schema.org/draft/2020-12/schema", **schema}

    def _to_json(self) -> dict[str, Any]:
        return asdict(self)  # type: ignore[call-overload, no-any-return]

    def to_json(self) -> dict[str, Any]:
        """The message as a JSON-ready dict, ``type`` and ``version`` first."""
        body = {k: v for k, v in self._to_json().items() if v is not None or k in self._nulls()}
        return {"type": self.TYPE, "version": self.VERSION, **body}

    @classmethod
    def _nulls(cls) -> set[str]:
        return {f.name for f in cls.FIELDS if f.nullable and f.required}

    def encode(self) -> bytes:
        """UTF-8 JSON bytes, ready to publish."""
        return dump_json(self.to_json())

    @classmethod
    def _from_fields(cls, values: dict[str, Any]) -> Self:
        values.pop("type", None)
        values.pop("version", None)
        return cls(**values)

    @classmethod
    def from_json(cls, obj: Any) -> Self:
        """Validate an already-parsed JSON value.

        Raises:
            SchemaError: naming the field at fault.
        """
        if cls.BARE and isinstance(obj, Mapping) and "type" not in obj:
            obj = {"type": cls.TYPE, "version": cls.VERSION, **obj}
        return cls._from_fields(decode_fields(cls.all_fields(), obj))

    @classmethod
    def decode(cls, payload: bytes | str) -> Self:
        """Parse and validate untrusted bytes.

        Raises:
            SchemaError: naming the field at fault.
        """
        return cls.from_json(parse_json(payload))


# --------------------------------------------------------------------------------------------
# Magnitudes


def _magnitude_fields() -> tuple[Field, ...]:
    return tuple(
        Field(e, "number", f"{e} magnitude, 0 (none) to 1 (strongest)", minimum=0.0, maximum=1.0)
        for e in EMOTIONS
    )


MAGNITUDES_FIELD = Field(
    "magnitudes", "object", "predicted emotion magnitudes", sub=_magnitude_fields()
)
#: Per-sentence confidence (message version 2; optional, absent from models without one).
CONFIDENCE_FIELD = Field(
    "confidence",
    "number",
    "how far the magnitudes can be trusted, 0 (not at all) to 1: the rate at which held-out "
    "sentences like this one had all five magnitudes within 0.25 of their labels; consumers "
    "damp low-confidence sentences towards their current state; absent when the model gives "
    "none",
    minimum=0.0,
    maximum=1.0,
    required=False,
)
#: Version of the messages that carry sentence magnitudes: 2 adds the optional ``confidence``.
#: Version 1 messages (or no version) still decode, with no confidence.
SENTENCE_MESSAGES_VERSION = 2


def _check_confidence(value: float | None) -> None:
    if value is not None and (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or not 0.0 <= value <= 1.0
    ):
        raise SchemaError(f"confidence: {value!r} is not a number in 0..1", field="confidence")


@dataclass(frozen=True)
class Magnitudes:
    """Five emotion magnitudes, each in 0..1 (the paper's morph weights)."""

    happy: float = 0.0
    sad: float = 0.0
    angry: float = 0.0
    afraid: float = 0.0
    surprised: float = 0.0

    def __post_init__(self) -> None:
        for name in EMOTIONS:
            value = getattr(self, name)
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not math.isfinite(value)
                or not 0.0 <= value <= 1.0
            ):
                raise SchemaError(
                    f"magnitudes.{name}: must be a number in 0..1", field=f"magnitudes.{name}"
                )

    @classmethod
    def from_sequence(cls, values: Sequence[float]) -> Magnitudes:
        """From five numbers in :data:`EMOTIONS` order; values are clipped to 0..1.

        Raises:
            SchemaError: not exactly five values, or a value is NaN.
        """
        if len(values) != len(EMOTIONS):
            raise SchemaError(f"expected {len(EMOTIONS)} magnitudes, got {len(values)}")
        clipped = []
        for name, v in zip(EMOTIONS, values, strict=True):
            fv = float(v)
            if math.isnan(fv):
                raise SchemaError(f"magnitudes.{name}: NaN", field=f"magnitudes.{name}")
            clipped.append(min(1.0, max(0.0, fv)))
        return cls(*clipped)

    @classmethod
    def from_json(cls, obj: Any) -> Magnitudes:
        return cls(**decode_fields(MAGNITUDES_FIELD.sub or (), obj, "magnitudes"))

    def as_tuple(self) -> tuple[float, float, float, float, float]:
        return (self.happy, self.sad, self.angry, self.afraid, self.surprised)

    def to_json(self, digits: int = rounding.MAGNITUDE_DECIMALS) -> dict[str, float]:
        """By emotion name, rounded to ``digits`` (the published precision unless a log line
        asks for fewer)."""
        return {e: round(v, digits) for e, v in zip(EMOTIONS, self.as_tuple(), strict=True)}

    def published(self) -> Magnitudes:
        """These magnitudes with the precision messages carry."""
        return Magnitudes(*(rounding.magnitude(v) for v in self.as_tuple()))


NEUTRAL = Magnitudes()


def _span_check(value: Any) -> None:
    if value[1] < value[0]:
        raise ValueError("end is before start")


SPAN_FIELD = Field(
    "span",
    "array",
    "[start_s, end_s] in seconds from the utterance start",
    items=Field("t", "number", minimum=0.0, maximum=86400.0),
    min_items=2,
    max_items=2,
    extra_check=_span_check,
)


# --------------------------------------------------------------------------------------------
# Input messages


@dataclass(frozen=True)
class UtteranceStart(JsonMessage):
    """Opens a streamed utterance on ``…/{utterance}/start``; raw PCM chunks follow."""

    TYPE: ClassVar[str] = "utterance.start"
    BARE: ClassVar[bool] = True  # producers often send the fields alone
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field(
            "sample_rate",
            "integer",
            "samples per second, Hz",
            minimum=MIN_SAMPLE_RATE,
            maximum=MAX_SAMPLE_RATE,
        ),
        Field("channels", "integer", "interleaved channels", minimum=1, maximum=2),
        Field(
            "format", "string", "sample format of the pcm chunks", enum=("s16le",), required=False
        ),
        Field("text", "string", "what is being said, if known", required=False),
        Field(
            "sentences",
            "array",
            "sentence spans given by the dialogue system, seconds",
            items=SPAN_FIELD,
            max_items=1000,
            required=False,
        ),
    )

    sample_rate: int
    channels: int = 1
    format: Literal["s16le"] = "s16le"
    text: str | None = None
    sentences: tuple[tuple[float, float], ...] | None = None


@dataclass(frozen=True)
class UtteranceEnd(JsonMessage):
    """Closes a streamed utterance; ``chunks`` lets the bridge detect a gap."""

    TYPE: ClassVar[str] = "utterance.end"
    BARE: ClassVar[bool] = True  # producers often send the fields alone
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field(
            "chunks",
            "integer",
            "number of pcm chunks sent (seq 0..chunks-1)",
            minimum=0,
            maximum=1_000_001,
        ),
    )

    chunks: int


@dataclass(frozen=True)
class Playback(JsonMessage):
    """The agent starts playing an utterance's audio now; frames line up with this time."""

    TYPE: ClassVar[str] = "utterance.playback"
    BARE: ClassVar[bool] = True  # producers often send the fields alone
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field(
            "started_at",
            "number",
            "wall-clock start of playback, seconds since the epoch",
            minimum=0.0,
            maximum=1e11,
        ),
    )

    started_at: float


@dataclass(frozen=True)
class WavHeader:
    """The facts of a RIFF/WAVE header, checked before the audio is handed to a worker.

    Attributes:
        sample_rate: Hz.
        channels: 1 or 2.
        bits: bits per sample (8, 16, 24 or 32).
        float_samples: IEEE float samples (format 3) rather than PCM (format 1).
        data_bytes: size of the ``data`` chunk as declared, bytes.
    """

    sample_rate: int
    channels: int
    bits: int
    float_samples: bool
    data_bytes: int

    @property
    def duration(self) -> float:
        """Seconds of audio in the data chunk."""
        frame = self.channels * self.bits // 8
        return (self.data_bytes // frame) / self.sample_rate if frame else 0.0


_WAVE_FORMAT_PCM = 1
_WAVE_FORMAT_FLOAT = 3
_WAVE_FORMAT_EXTENSIBLE = 0xFFFE


def parse_wav_header(data: bytes, *, limit: int = MAX_WAV_BYTES) -> WavHeader:
    """Check a WAV file's header (RIFF, fmt, data chunks) without decoding samples.

    Raises:
        SchemaError: too large, not RIFF/WAVE, an unsupported format, rate or channel count, or a
            truncated header.
    """
    if len(data) > limit:
        raise SchemaError(f"WAV is {len(data)} bytes, over the {limit} byte limit")
    if len(data) < 12 or data[:4] != b"RIFF" or data[8:12] != b"WAVE":
        raise SchemaError("not a RIFF/WAVE file")
    pos = 12
    fmt: tuple[int, int, int, int] | None = None
    while pos + 8 <= len(data):
        chunk_id = data[pos : pos + 4]
        (size,) = struct.unpack_from("<I", data, pos + 4)
        body = pos + 8
        if chunk_id == b"fmt ":
            if size < 16 or body + 16 > len(data):
                raise SchemaError("WAV fmt chunk is truncated")
            tag, channels, rate, _, _, bits = struct.unpack_from("<HHIIHH", data, body)
            if tag == _WAVE_FORMAT_EXTENSIBLE and size >= 40 and body + 40 <= len(data):
                (tag,) = struct.unpack_from("<H", data, body + 24)
            fmt = (tag, channels, rate, bits)
        elif chunk_id == b"data":
            if fmt is None:
                raise SchemaError("WAV data chunk comes before its fmt chunk")
            tag, channels, rate, bits = fmt
            if tag not in (_WAVE_FORMAT_PCM, _WAVE_FORMAT_FLOAT):
                raise SchemaError(f"WAV sample format {tag} is not PCM or IEEE float")
            if tag == _WAVE_FORMAT_PCM and bits not in (8, 16, 24, 32):
                raise SchemaError(f"WAV PCM with {bits} bits per sample is not supported")
            if tag == _WAVE_FORMAT_FLOAT and bits != 32:
                raise SchemaError(f"WAV float with {bits} bits per sample is not supported")
            if channels not in (1, 2):
                raise SchemaError(f"WAV has {channels} channels; 1 or 2 are supported")
            if not MIN_SAMPLE_RATE <= rate <= MAX_SAMPLE_RATE:
                raise SchemaError(
                    f"WAV sample rate {rate} Hz is outside {MIN_SAMPLE_RATE}..{MAX_SAMPLE_RATE}"
                )
            # Streaming writers put 0 or 0xFFFFFFFF here; take what is actually present.
            available = len(data) - body
            declared = size if 0 < size < 0xFFFFFFFF else available
            return WavHeader(
                rate, channels, bits, tag == _WAVE_FORMAT_FLOAT, min(declared, available)
            )
        pos = body + size + (size & 1)
    raise SchemaError("WAV has no data chunk (truncated?)")


@dataclass(frozen=True)
class WavUtterance:
    """One whole utterance as WAV bytes (``…/{utterance}/wav`` or Hermes ``playBytes``)."""

    agent: str
    utterance: str
    wav: bytes
    header: WavHeader

    @classmethod
    def decode(
        cls, agent: str, utterance: str, payload: bytes, *, limit: int = MAX_WAV_BYTES
    ) -> WavUtterance:
        """Check the header of an incoming WAV.

        Raises:
            SchemaError: see :func:`parse_wav_header`.
        """
        return cls(agent, utterance, bytes(payload), parse_wav_header(payload, limit=limit))


@dataclass(frozen=True)
class PcmChunk:
    """One raw chunk of a streamed utterance (``…/{utterance}/pcm/{seq}``), s16le interleaved."""

    agent: str
    utterance: str
    seq: int
    data: bytes

    @classmethod
    def decode(
        cls,
        agent: str,
        utterance: str,
        seq: int,
        payload: bytes,
        *,
        limit: int = MAX_PCM_CHUNK_BYTES,
    ) -> PcmChunk:
        """Check a chunk's size.

        Raises:
            SchemaError: over the chunk limit.
        """
        if len(payload) > limit:
            raise SchemaError(f"pcm chunk is {len(payload)} bytes, over the {limit} byte limit")
        return cls(agent, utterance, seq, bytes(payload))


# --------------------------------------------------------------------------------------------
# Output messages


@dataclass(frozen=True)
class SentenceMagnitudes(JsonMessage):
    """Base of the two messages that carry one sentence's magnitudes: ``emotion`` on MQTT
    (:class:`SentenceEmotion`) and ``sentence`` to viewers (:class:`schemas.ws.SentenceMessage`).

    Version 2 adds the optional ``confidence`` (0..1, keyword-only; ``None``: not given).
    """

    VERSION: ClassVar[int] = SENTENCE_MESSAGES_VERSION
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("agent", "id", "agent id"),
        Field("utterance", "id", "utterance id"),
        Field(
            "sentence",
            "integer",
            "sentence index in the utterance, from 0",
            minimum=0,
            maximum=10_000,
        ),
        Field("start", "number", "sentence start, seconds from the utterance start", minimum=0.0),
        Field("end", "number", "sentence end, seconds from the utterance start", minimum=0.0),
        MAGNITUDES_FIELD,
        CONFIDENCE_FIELD,
    )

    agent: str
    utterance: str
    sentence: int
    start: float
    end: float
    magnitudes: Magnitudes
    confidence: float | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        _check_confidence(self.confidence)

    def _to_json(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "utterance": self.utterance,
            "sentence": self.sentence,
            "start": rounding.seconds(self.start),
            "end": rounding.seconds(self.end),
            "magnitudes": self.magnitudes.to_json(),
            "confidence": None if self.confidence is None else rounding.magnitude(self.confidence),
        }

    @classmethod
    def _from_fields(cls, values: dict[str, Any]) -> Self:
        values["magnitudes"] = Magnitudes(**values["magnitudes"])
        return super()._from_fields(values)


@dataclass(frozen=True)
class SentenceEmotion(SentenceMagnitudes):
    """Magnitudes of one sentence, published on ``eca/{agent}/emotion``."""

    TYPE: ClassVar[str] = "emotion"
    FIELDS: ClassVar[tuple[Field, ...]] = (
        *SentenceMagnitudes.FIELDS,
        Field("model", "string", "model id that produced the magnitudes", max_length=200),
    )

    model: str

    def _to_json(self) -> dict[str, Any]:
        return {**super()._to_json(), "model": self.model}


SENTENCE_FIELDS: tuple[Field, ...] = (
    Field("index", "integer", "sentence index, from 0", minimum=0, maximum=10_000),
    Field("start", "number", "seconds from the utterance start", minimum=0.0),
    Field("end", "number", "seconds from the utterance start", minimum=0.0),
    MAGNITUDES_FIELD,
    CONFIDENCE_FIELD,
)


@dataclass(frozen=True)
class SentenceAnalysis:
    """One sentence of an analysis: its span (seconds), magnitudes and optional confidence."""

    index: int
    start: float
    end: float
    magnitudes: Magnitudes
    confidence: float | None = field(default=None, kw_only=True)

    def __post_init__(self) -> None:
        _check_confidence(self.confidence)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "index": self.index,
            "start": rounding.seconds(self.start),
            "end": rounding.seconds(self.end),
            "magnitudes": self.magnitudes.to_json(),
        }
        if self.confidence is not None:
            out["confidence"] = rounding.magnitude(self.confidence)
        return out

    def published(self) -> SentenceAnalysis:
        """This sentence with the numbers an analysis message carries (what a decoder gets)."""
        confidence = None if self.confidence is None else rounding.magnitude(self.confidence)
        return SentenceAnalysis(
            self.index,
            rounding.seconds(self.start),
            rounding.seconds(self.end),
            self.magnitudes.published(),
            confidence=confidence,
        )


#: Longest voice envelope accepted (10 minutes at 100 Hz).
MAX_ENVELOPE_POINTS = 60_000
#: Longest viseme track accepted, frames (a security limit: 5 minutes at 100 Hz, 450 kB of
#: frames, 600 kB of base64, so a whole analysis stays under :data:`MAX_JSON_BYTES`).
MAX_VISEME_FRAMES = 30_000
#: Viseme frame rate the predictor produces, Hz.
VISEME_RATE_HZ = 100.0


@dataclass(frozen=True)
class VisemeTrack:
    """An utterance's viseme weights, compact: one byte per viseme per frame.

    Frame ``i`` is at ``i / rate`` seconds from the utterance start; its 15 bytes are the
    weights of :data:`VISEMES` in that order, each ``round(255 * w)`` (so 1/510 is the largest
    rounding error). On the wire: ``{"rate": 100, "data": base64 of the frames, frame-major}``.

    Attributes:
        rate: frames per second, Hz.
        data: ``frames x 15`` bytes.
    """

    rate: float
    data: bytes

    def __post_init__(self) -> None:
        if not isinstance(self.data, bytes):
            raise SchemaError("visemes.data: must be bytes", field="visemes.data")
        if len(self.data) % len(VISEMES):
            raise SchemaError(
                f"visemes.data: {len(self.data)} bytes is not a whole number of "
                f"{len(VISEMES)}-viseme frames",
                field="visemes.data",
            )
        if len(self.data) > MAX_VISEME_FRAMES * len(VISEMES):
            raise SchemaError(
                f"visemes.data: over the {MAX_VISEME_FRAMES} frame limit", field="visemes.data"
            )
        rate = self.rate
        if isinstance(rate, bool) or not isinstance(rate, int | float) or not 1.0 <= rate <= 1000:
            raise SchemaError("visemes.rate: must be a number in 1..1000", field="visemes.rate")

    @classmethod
    def from_weights(cls, frames: Sequence[Sequence[float]], rate: float) -> VisemeTrack:
        """Quantise weight frames (each 15 numbers, clipped to 0..1; NaN is 0)."""
        out = bytearray()
        for frame in frames:
            if len(frame) != len(VISEMES):
                raise SchemaError(f"a viseme frame has {len(VISEMES)} weights, got {len(frame)}")
            for w in frame:
                v = float(w)
                out.append(round(255.0 * (v if 0.0 < v < 1.0 else (1.0 if v >= 1.0 else 0.0))))
        return cls(float(rate), bytes(out))

    @property
    def frames(self) -> int:
        """Number of frames."""
        return len(self.data) // len(VISEMES)

    def weights(self) -> list[tuple[float, ...]]:
        """The frames as weights in 0..1, one tuple of 15 per frame."""
        n = len(VISEMES)
        d = self.data
        return [tuple(b / 255.0 for b in d[i : i + n]) for i in range(0, len(d), n)]

    def to_json(self) -> dict[str, Any]:
        return {"rate": self.rate, "data": base64.b64encode(self.data).decode("ascii")}

    @classmethod
    def from_json(cls, obj: Mapping[str, Any]) -> VisemeTrack:
        """From the decoded ``visemes`` object (already shape-checked by its field table).

        Raises:
            SchemaError: ``data`` is not base64 of whole frames, or too long.
        """
        text = obj["data"]
        try:
            data = base64.b64decode(text, validate=True)
        except (binascii.Error, ValueError):
            raise SchemaError("visemes.data: not base64", field="visemes.data") from None
        return cls(float(obj["rate"]), data)


VISEMES_FIELD = Field(
    "visemes",
    "object",
    "the utterance's viseme track: 'rate' frames per second, frame i at i/rate s; 'data' the "
    "frames as base64, frame-major, 15 bytes per frame (sil PP FF TH DD kk CH SS nn RR aa E I "
    "O U), each round(255 * weight). Absent when not computed (older bridges, no audio).",
    required=False,
    sub=(
        Field("rate", "number", "frames per second, Hz", minimum=1.0, maximum=1000.0),
        Field(
            "data",
            "string",
            "base64 (RFC 4648, with padding) of frames x 15 bytes",
            # 4 base64 characters per 3 bytes, rounded up: the frame limit as a length limit.
            max_length=-(-MAX_VISEME_FRAMES * len(VISEMES) // 3) * 4,
        ),
    ),
)


@dataclass(frozen=True)
class Analysis(JsonMessage):
    """Everything the animation engine needs about one utterance, on ``eca/{agent}/analysis``.

    Other bridge instances animate from this message without redoing the audio work.
    """

    TYPE: ClassVar[str] = "analysis"
    #: 2: sentences carry the optional ``confidence``; version 1 messages still decode.
    VERSION: ClassVar[int] = SENTENCE_MESSAGES_VERSION
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("agent", "id", "agent id"),
        Field("utterance", "id", "utterance id"),
        Field("duration", "number", "utterance length, seconds", minimum=0.0, maximum=86400.0),
        Field(
            "sentences",
            "array",
            "sentences in time order",
            items=Field("sentence", "object", sub=SENTENCE_FIELDS),
            max_items=10_000,
        ),
        Field(
            "envelope_rate", "number", "sample rate of envelope_db, Hz", minimum=1.0, maximum=1000.0
        ),
        Field(
            "envelope_db",
            "array",
            "voice RMS level, dB re full scale, one value per 1/envelope_rate s from t=0",
            items=Field("db", "number", minimum=-200.0, maximum=20.0),
            max_items=MAX_ENVELOPE_POINTS,
        ),
        Field("model", "string", "model id that produced the magnitudes", max_length=200),
        Field(
            "no_speech",
            "boolean",
            "true when no speech was found (all magnitudes 0)",
            required=False,
        ),
        Field(
            "started_at",
            "number",
            "when playback of the utterance starts, seconds since the epoch (the playback "
            "event's time, else when the analysis was ready plus a start delay); every bridge "
            "animates from this, so their frames agree",
            minimum=0.0,
            maximum=1e11,
            required=False,
        ),
        VISEMES_FIELD,
    )

    agent: str
    utterance: str
    duration: float
    sentences: tuple[SentenceAnalysis, ...]
    envelope_rate: float
    envelope_db: tuple[float, ...]
    model: str
    no_speech: bool = False
    started_at: float | None = None
    visemes: VisemeTrack | None = None

    def _to_json(self) -> dict[str, Any]:
        return {
            "agent": self.agent,
            "utterance": self.utterance,
            "duration": rounding.seconds(self.duration),
            "sentences": [s.to_json() for s in self.sentences],
            "envelope_rate": self.envelope_rate,
            "envelope_db": [rounding.level_db(v) for v in self.envelope_db],
            "model": self.model,
            "no_speech": self.no_speech,
            "started_at": self.started_at,
            "visemes": None if self.visemes is None else self.visemes.to_json(),
        }

    @classmethod
    def _from_fields(cls, values: dict[str, Any]) -> Analysis:
        if values.get("visemes") is not None:
            values["visemes"] = VisemeTrack.from_json(values["visemes"])
        values["sentences"] = tuple(
            SentenceAnalysis(
                s["index"],
                s["start"],
                s["end"],
                Magnitudes(**s["magnitudes"]),
                confidence=s.get("confidence"),
            )
            for s in values["sentences"]
        )
        return super()._from_fields(values)

    def sentence_events(self) -> list[SentenceEmotion]:
        """One :class:`SentenceEmotion` per sentence."""
        return [
            SentenceEmotion(
                self.agent,
                self.utterance,
                s.index,
                s.start,
                s.end,
                s.magnitudes,
                self.model,
                confidence=s.confidence,
            )
            for s in self.sentences
        ]


#: Error codes carried by :class:`ErrorEvent`.
ERROR_CODES: tuple[str, ...] = (
    "bad_topic",  # an id in the topic is invalid
    "bad_payload",  # JSON of the wrong shape, or not JSON
    "bad_audio",  # audio that cannot be decoded
    "too_large",  # over a byte or duration limit
    "stream_gap",  # chunks missing or out of order in a streamed utterance
    "stream_protocol",  # end without start, chunk without start, duplicate start
    "overloaded",  # a bounded queue was full; the input was not analysed
    "worker_crashed",  # an analysis worker died; the input was not analysed
    "timeout",  # analysis took longer than allowed, or a stream went idle
    "shutdown",  # the bridge stopped before this input was analysed
    "internal",  # a bug; details in the bridge's log
)


@dataclass(frozen=True)
class ErrorEvent(JsonMessage):
    """A rejected input, on ``eca/{agent}/error``: every rejected input produces exactly one."""

    TYPE: ClassVar[str] = "error"
    FIELDS: ClassVar[tuple[Field, ...]] = (
        Field("code", "string", "machine-readable reason", enum=ERROR_CODES),
        Field(
            "agent", "string", "agent id as given (may be invalid)", max_length=300, nullable=True
        ),
        Field(
            "utterance",
            "string",
            "utterance id as given (may be invalid)",
            max_length=300,
            nullable=True,
        ),
        Field("message", "string", "human-readable reason"),
    )

    code: str
    agent: str | None
    utterance: str | None
    message: str


StatusState = Literal["online", "offline"]


@dataclass(frozen=True)
class Status:
    """Retained bridge status on ``eca/_bridge/{id}/status``: the plain text ``online`` or
    ``offline`` (the last will), as home-automation availability topics use."""

    state: StatusState

    def encode(self) -> bytes:
        return self.state.encode()

    @classmethod
    def decode(cls, payload: bytes) -> Status:
        """Raises: SchemaError: the payload is neither ``online`` nor ``offline``."""
        if payload == b"online":
            return cls("online")
        if payload == b"offline":
            return cls("offline")
        raise SchemaError("status must be 'online' or 'offline'")
