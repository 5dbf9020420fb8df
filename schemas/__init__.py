"""emomorph's message contracts: topics, MQTT and WebSocket messages, EmotionML, schema export.

Standard library only; every other package of emomorph imports from here, never the reverse.
Anything invalid from the network raises :class:`SchemaError`.
"""

from schemas.emotionml import BIG6_NAMES, EmotionMLDocument, paper_tags
from schemas.errors import SchemaError
from schemas.messages import (
    EMOTIONS,
    ENVELOPE_RATE_HZ,
    ERROR_CODES,
    MAX_JSON_BYTES,
    MAX_PCM_CHUNK_BYTES,
    MAX_WAV_BYTES,
    NEUTRAL,
    Analysis,
    ErrorEvent,
    JsonMessage,
    Magnitudes,
    PcmChunk,
    Playback,
    SentenceAnalysis,
    SentenceEmotion,
    Status,
    UtteranceEnd,
    UtteranceStart,
    WavHeader,
    WavUtterance,
    parse_json,
    parse_wav_header,
)
from schemas.topics import MAX_ID_BYTES, SHARE_GROUP, TopicMatch, Topics, validate_id
from schemas.ws import (
    MAX_CLIENT_MESSAGE_BYTES,
    PROFILES,
    FrameMessage,
    HelloMessage,
    RigMessage,
    SentenceMessage,
    decode_client_message,
)

__all__ = [
    "BIG6_NAMES",
    "EMOTIONS",
    "ENVELOPE_RATE_HZ",
    "ERROR_CODES",
    "MAX_CLIENT_MESSAGE_BYTES",
    "MAX_ID_BYTES",
    "MAX_JSON_BYTES",
    "MAX_PCM_CHUNK_BYTES",
    "MAX_WAV_BYTES",
    "NEUTRAL",
    "PROFILES",
    "SHARE_GROUP",
    "Analysis",
    "EmotionMLDocument",
    "ErrorEvent",
    "FrameMessage",
    "HelloMessage",
    "JsonMessage",
    "Magnitudes",
    "PcmChunk",
    "Playback",
    "RigMessage",
    "SchemaError",
    "SentenceAnalysis",
    "SentenceEmotion",
    "SentenceMessage",
    "Status",
    "TopicMatch",
    "Topics",
    "UtteranceEnd",
    "UtteranceStart",
    "WavHeader",
    "WavUtterance",
    "decode_client_message",
    "paper_tags",
    "parse_json",
    "parse_wav_header",
    "validate_id",
]
