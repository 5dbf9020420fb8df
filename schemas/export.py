"""Export the contracts: JSON Schema per JSON message and an AsyncAPI 3.0 document.

``python -m schemas.export docs`` (``make schemas``) writes ``docs/schemas/<type>.json`` and
``docs/asyncapi.yaml``. A test regenerates both in memory and fails when the checked-in files
differ, so the published contract cannot go stale.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

from schemas import __name__ as _pkg
from schemas.frames import MqttFrame, MqttRig
from schemas.messages import (
    Analysis,
    ErrorEvent,
    JsonMessage,
    Playback,
    SentenceEmotion,
    UtteranceEnd,
    UtteranceStart,
)
from schemas.topics import SHARE_GROUP
from schemas.ws import FrameMessage, HelloMessage, RigMessage, SentenceMessage

MESSAGES: tuple[type[JsonMessage], ...] = (
    UtteranceStart,
    UtteranceEnd,
    Playback,
    SentenceEmotion,
    Analysis,
    ErrorEvent,
    RigMessage,
    FrameMessage,
    SentenceMessage,
    HelloMessage,
    MqttRig,
    MqttFrame,
)
VERSION = "1.1.0"


def schema_file_name(cls: type[JsonMessage]) -> str:
    return f"{cls.TYPE}.json"


def json_schemas() -> dict[str, dict[str, Any]]:
    """File name to JSON Schema for every JSON message."""
    return {schema_file_name(cls): cls.json_schema() for cls in MESSAGES}


def _ref(cls: type[JsonMessage]) -> dict[str, str]:
    return {"$ref": f"#/components/messages/{cls.__name__}"}


def asyncapi() -> dict[str, Any]:
    """The AsyncAPI 3.0 document describing the MQTT and WebSocket interfaces."""
    agent = {"description": "agent id (1-128 bytes, no / + # or control characters)"}
    utterance = {"description": "utterance id (same rules as agent)"}
    channels: dict[str, Any] = {
        "utteranceWav": {
            "address": "{prefix}/{agent}/utterance/{utterance}/wav",
            "description": "One whole utterance as WAV bytes (8-48 kHz, mono or stereo, "
            "16/24-bit PCM or 32-bit float). QoS 1.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent, "utterance": utterance},
            "messages": {"wav": {"$ref": "#/components/messages/WavUtterance"}},
        },
        "utteranceStart": {
            "address": "{prefix}/{agent}/utterance/{utterance}/start",
            "description": "Opens a streamed utterance.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent, "utterance": utterance},
            "messages": {"start": _ref(UtteranceStart)},
        },
        "utterancePcm": {
            "address": "{prefix}/{agent}/utterance/{utterance}/pcm/{seq}",
            "description": "Raw s16le chunks of a streamed utterance, seq from 0.",
            "parameters": {
                "prefix": {"default": "eca"},
                "agent": agent,
                "utterance": utterance,
                "seq": {"description": "chunk index"},
            },
            "messages": {"pcm": {"$ref": "#/components/messages/PcmChunk"}},
        },
        "utteranceEnd": {
            "address": "{prefix}/{agent}/utterance/{utterance}/end",
            "description": "Closes a streamed utterance; chunks lets a gap be detected.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent, "utterance": utterance},
            "messages": {"end": _ref(UtteranceEnd)},
        },
        "utterancePlayback": {
            "address": "{prefix}/{agent}/utterance/{utterance}/playback",
            "description": "When the agent starts playing the utterance's audio.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent, "utterance": utterance},
            "messages": {"playback": _ref(Playback)},
        },
        "hermesPlayBytes": {
            "address": "hermes/audioServer/{siteId}/playBytes/{requestId}",
            "description": "Rhasspy/Hermes audio: agent = siteId, utterance = requestId.",
            "parameters": {"siteId": agent, "requestId": utterance},
            "messages": {"wav": {"$ref": "#/components/messages/WavUtterance"}},
        },
        "emotion": {
            "address": "{prefix}/{agent}/emotion",
            "description": "Magnitudes per sentence.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"emotion": _ref(SentenceEmotion)},
        },
        "emotionml": {
            "address": "{prefix}/{agent}/emotionml",
            "description": "One W3C EmotionML 1.0 document per utterance (big6 vocabulary).",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"emotionml": {"$ref": "#/components/messages/EmotionML"}},
        },
        "analysis": {
            "address": "{prefix}/{agent}/analysis",
            "description": "Sentences with magnitudes and the voice envelope of an utterance.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"analysis": _ref(Analysis)},
        },
        "error": {
            "address": "{prefix}/{agent}/error",
            "description": "One event per rejected input.",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"error": _ref(ErrorEvent)},
        },
        "status": {
            "address": "{prefix}/_bridge/{bridge}/status",
            "description": "Retained 'online'/'offline' (the last will).",
            "parameters": {
                "prefix": {"default": "eca"},
                "bridge": {"description": "bridge client id"},
            },
            "messages": {"status": {"$ref": "#/components/messages/Status"}},
        },
        "frameRig": {
            "address": "{prefix}/{agent}/rig",
            "description": "With --mqtt-frames: the rig of the agent's frames, retained, QoS 1 "
            "(target names in weight order and the rig id frames refer to).",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"rig": _ref(MqttRig)},
        },
        "frames": {
            "address": "{prefix}/{agent}/frames",
            "description": "With --mqtt-frames: one weight frame per tick, QoS 0, not retained; "
            "a broker's websockets listener serves them to viewers (?mqtt=ws://HOST:PORT).",
            "parameters": {"prefix": {"default": "eca"}, "agent": agent},
            "messages": {"frame": _ref(MqttFrame)},
        },
        "viewer": {
            "address": "/ws/{agent}",
            "description": "WebSocket for viewers: rig first, then frames and sentences. "
            "Query: profile=emotion|arkit|vrm, token=.",
            "parameters": {"agent": agent},
            "messages": {
                "rig": _ref(RigMessage),
                "frame": _ref(FrameMessage),
                "sentence": _ref(SentenceMessage),
                "hello": _ref(HelloMessage),
            },
        },
    }

    def op(action: str, channel: str, summary: str, *msgs: str) -> dict[str, Any]:
        return {
            "action": action,
            "channel": {"$ref": f"#/channels/{channel}"},
            "summary": summary,
            "messages": [{"$ref": f"#/channels/{channel}/messages/{m}"} for m in msgs],
        }

    operations = {
        "receiveWav": op("receive", "utteranceWav", "Analyse a whole utterance.", "wav"),
        "receiveStart": op("receive", "utteranceStart", "Open a stream.", "start"),
        "receivePcm": op("receive", "utterancePcm", "Append a chunk.", "pcm"),
        "receiveEnd": op("receive", "utteranceEnd", "Close a stream.", "end"),
        "receivePlayback": op("receive", "utterancePlayback", "Align frames.", "playback"),
        "receiveHermes": op("receive", "hermesPlayBytes", "Analyse Hermes audio.", "wav"),
        "sendEmotion": op("send", "emotion", "Per-sentence magnitudes.", "emotion"),
        "sendEmotionML": op("send", "emotionml", "EmotionML per utterance.", "emotionml"),
        "sendAnalysis": op("send", "analysis", "Analysis for animation.", "analysis"),
        "sendError": op("send", "error", "Rejected inputs.", "error"),
        "sendStatus": op("send", "status", "Bridge availability.", "status"),
        "sendFrameRig": op("send", "frameRig", "Rig of the MQTT frames.", "rig"),
        "sendFrames": op("send", "frames", "Weight frames over MQTT.", "frame"),
        "sendViewer": op("send", "viewer", "Rig, frames, sentences.", "rig", "frame", "sentence"),
        "receiveHello": op("receive", "viewer", "Retarget to the viewer's mesh.", "hello"),
    }
    messages: dict[str, Any] = {
        cls.__name__: {
            "name": cls.TYPE,
            "contentType": "application/json",
            "payload": {"$ref": f"#/components/schemas/{cls.__name__}"},
        }
        for cls in MESSAGES
    }
    messages["WavUtterance"] = {
        "name": "wav",
        "contentType": "audio/wav",
        "payload": {"type": "string", "format": "binary"},
    }
    messages["PcmChunk"] = {
        "name": "pcm",
        "contentType": "application/octet-stream",
        "payload": {"type": "string", "format": "binary"},
    }
    messages["EmotionML"] = {
        "name": "emotionml",
        "contentType": "application/emotionml+xml",
        "payload": {"type": "string"},
    }
    messages["Status"] = {
        "name": "status",
        "contentType": "text/plain",
        "payload": {"type": "string", "enum": ["online", "offline"]},
    }
    schemas = {}
    for cls in MESSAGES:
        s = cls.json_schema()
        s.pop("$schema", None)
        schemas[cls.__name__] = s
    return {
        "asyncapi": "3.0.0",
        "info": {
            "title": "emomorph",
            "version": VERSION,
            "description": "Speech in over MQTT; emotion magnitudes, analyses and errors out "
            "over MQTT; weight frames out over WebSocket. Generated by "
            f"`python -m {_pkg}.export`; do not edit by hand.",
            "license": {"name": "GPL-3.0-or-later"},
        },
        "defaultContentType": "application/json",
        "servers": {
            "broker": {
                "host": "localhost:1883",
                "protocol": "mqtt",
                "protocolVersion": "5",
                "description": f"Analysis workers share input through "
                f"$share/{SHARE_GROUP}/... subscriptions.",
            },
            "viewers": {"host": "127.0.0.1:8765", "protocol": "ws"},
        },
        "channels": channels,
        "operations": operations,
        "components": {"messages": messages, "schemas": schemas},
    }


_PLAIN = re.compile(r"^[A-Za-z_][A-Za-z0-9_.\-]*$")
_RESERVED = {"true", "false", "null", "yes", "no", "on", "off", "y", "n", "~"}


def _scalar(value: Any) -> str:
    if value is None:
        return "null"
    if value is True:
        return "true"
    if value is False:
        return "false"
    if isinstance(value, int | float):
        return json.dumps(value)
    text = str(value)
    if _PLAIN.match(text) and text.lower() not in _RESERVED:
        return text
    return json.dumps(text, ensure_ascii=False)  # a JSON string is a valid YAML scalar


def to_yaml(value: Any, indent: int = 0) -> str:
    """A small YAML emitter for JSON-shaped data (block style, deterministic)."""
    pad = "  " * indent
    lines: list[str] = []
    if isinstance(value, dict):
        if not value:
            return pad + "{}\n"
        for key, item in value.items():
            k = _scalar(key)
            if isinstance(item, dict | list) and item:
                lines.append(f"{pad}{k}:\n{to_yaml(item, indent + 1)}")
            elif isinstance(item, dict):
                lines.append(f"{pad}{k}: {{}}\n")
            elif isinstance(item, list):
                lines.append(f"{pad}{k}: []\n")
            else:
                lines.append(f"{pad}{k}: {_scalar(item)}\n")
        return "".join(lines)
    if isinstance(value, list):
        for item in value:
            if isinstance(item, dict) and item:
                body = to_yaml(item, indent + 1)
                lines.append(f"{pad}- {body.lstrip()}")
            elif isinstance(item, list) and item:
                lines.append(f"{pad}-\n{to_yaml(item, indent + 1)}")
            else:
                lines.append(f"{pad}- {_scalar(item)}\n")
        return "".join(lines)
    return pad + _scalar(value) + "\n"


def rendered_files() -> dict[str, str]:
    """Relative path under docs/ to file text, for everything this module writes."""
    files = {
        f"schemas/{name}": json.dumps(schema, indent=2) + "\n"
        for name, schema in json_schemas().items()
    }
    files["asyncapi.yaml"] = (
        "# Generated by `python -m schemas.export docs` (make schemas). Do not edit.\n"
        + to_yaml(asyncapi())
    )
    return files


def main(argv: list[str]) -> int:
    out = Path(argv[0] if argv else "docs")
    for rel, text in rendered_files().items():
        path = out / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    sys.stdout.write(f"wrote {len(rendered_files())} files under {out}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
