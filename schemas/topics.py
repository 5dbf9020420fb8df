"""MQTT topic names: a builder for every topic emomorph uses and a parser for input topics.

Identifiers (agent, utterance, site and request ids) travel inside topic levels and end up in log
lines and WebSocket paths, so they are validated before use: no ``/``, ``+``, ``#`` (MQTT level
separator and wildcards), no NUL or other control characters, 1 to 128 bytes of UTF-8.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from schemas.errors import SchemaError

#: Maximum identifier length in UTF-8 bytes (a security limit: ids become topic levels and paths).
MAX_ID_BYTES = 128
#: JSON Schema pattern equivalent to :func:`validate_id`.
ID_PATTERN = r"^[^/+#\u0000-\u001f\u007f]+$"
#: Shared-subscription group used by analysis workers (MQTT v5, section 4.8.2).
SHARE_GROUP = "emomorph"
#: Largest chunk sequence number accepted on ``.../pcm/{seq}``.
MAX_SEQ = 1_000_000

InputKind = Literal["wav", "start", "pcm", "end", "playback"]


def validate_id(value: str) -> str:
    """Return ``value`` if it is a valid identifier.

    Raises:
        SchemaError: the id is empty, too long, or holds a forbidden character.
    """
    if not value:
        raise SchemaError("id is empty")
    if len(value.encode("utf-8", "surrogatepass")) > MAX_ID_BYTES:
        raise SchemaError(f"id is longer than {MAX_ID_BYTES} bytes")
    for ch in value:
        if ch in "/+#" or ord(ch) < 0x20 or ord(ch) == 0x7F:
            raise SchemaError(f"id holds a forbidden character {ch!r}")
        if 0xD800 <= ord(ch) <= 0xDFFF:
            raise SchemaError("id holds an unpaired surrogate")
    return value


@dataclass(frozen=True)
class TopicMatch:
    """A parsed input topic.

    Attributes:
        kind: ``wav`` (whole utterance, also Hermes playBytes), ``start``, ``pcm``, ``end`` or
            ``playback``.
        agent: the agent id (Hermes: the siteId).
        utterance: the utterance id (Hermes: the requestId).
        seq: chunk index for ``pcm``, else ``None``.
        hermes: whether the topic came in through the Rhasspy/Hermes compatibility path.
    """

    kind: InputKind
    agent: str
    utterance: str
    seq: int | None = None
    hermes: bool = False


class Topics:
    """Topic builder for one prefix (default ``eca``).

    Example:
        >>> t = Topics("eca")
        >>> t.wav("robot", "u1")
        'eca/robot/utterance/u1/wav'
    """

    def __init__(self, prefix: str = "eca") -> None:
        for level in prefix.split("/"):
            validate_id(level)
        self.prefix = prefix

    # input topics -----------------------------------------------------------------------------
    def utterance(self, agent: str, utterance: str) -> str:
        return f"{self.prefix}/{validate_id(agent)}/utterance/{validate_id(utterance)}"

    def wav(self, agent: str, utterance: str) -> str:
        return f"{self.utterance(agent, utterance)}/wav"

    def start(self, agent: str, utterance: str) -> str:
        return f"{self.utterance(agent, utterance)}/start"

    def pcm(self, agent: str, utterance: str, seq: int) -> str:
        if not 0 <= seq <= MAX_SEQ:
            raise SchemaError(f"seq must be in 0..{MAX_SEQ}")
        return f"{self.utterance(agent, utterance)}/pcm/{seq}"

    def end(self, agent: str, utterance: str) -> str:
        return f"{self.utterance(agent, utterance)}/end"

    def playback(self, agent: str, utterance: str) -> str:
        return f"{self.utterance(agent, utterance)}/playback"

    @staticmethod
    def hermes_play_bytes(site_id: str, request_id: str) -> str:
        return f"hermes/audioServer/{validate_id(site_id)}/playBytes/{validate_id(request_id)}"

    # output topics ----------------------------------------------------------------------------
    def emotion(self, agent: str) -> str:
        return f"{self.prefix}/{validate_id(agent)}/emotion"

    def emotionml(self, agent: str) -> str:
        return f"{self.prefix}/{validate_id(agent)}/emotionml"

    def analysis(self, agent: str) -> str:
        return f"{self.prefix}/{validate_id(agent)}/analysis"

    def error(self, agent: str) -> str:
        return f"{self.prefix}/{validate_id(agent)}/error"

    def rig(self, agent: str) -> str:
        """Retained rig of the agent's MQTT frames (:class:`schemas.frames.MqttRig`)."""
        return f"{self.prefix}/{validate_id(agent)}/rig"

    def frames(self, agent: str) -> str:
        """The agent's weight frames, one message per tick (:class:`schemas.frames.MqttFrame`)."""
        return f"{self.prefix}/{validate_id(agent)}/frames"

    def status(self, bridge_id: str) -> str:
        return f"{self.prefix}/_bridge/{validate_id(bridge_id)}/status"

    # subscription filters ---------------------------------------------------------------------
    def audio_filters(self, shared: bool = False) -> list[str]:
        """Filters for utterance audio; ``shared`` wraps them in ``$share/emomorph/``."""
        base = [
            f"{self.prefix}/+/utterance/+/wav",
            f"{self.prefix}/+/utterance/+/start",
            f"{self.prefix}/+/utterance/+/pcm/+",
            f"{self.prefix}/+/utterance/+/end",
            "hermes/audioServer/+/playBytes/+",
        ]
        if shared:
            return [f"$share/{SHARE_GROUP}/{f}" for f in base]
        return base

    def playback_filter(self) -> str:
        return f"{self.prefix}/+/utterance/+/playback"

    def analysis_filter(self) -> str:
        return f"{self.prefix}/+/analysis"

    # parsing ----------------------------------------------------------------------------------
    def parse(self, topic: str) -> TopicMatch | None:
        """Parse an input topic.

        Returns:
            the match, or ``None`` when the topic is not an emomorph input topic (the caller
            ignores it).

        Raises:
            SchemaError: the topic is ours but an id or the sequence number is invalid.
        """
        levels = topic.split("/")
        if (
            len(levels) == 5
            and levels[0] == "hermes"
            and levels[1] == "audioServer"
            and levels[3] == "playBytes"
        ):
            return TopicMatch("wav", validate_id(levels[2]), validate_id(levels[4]), hermes=True)
        plen = len(self.prefix.split("/"))
        if "/".join(levels[:plen]) != self.prefix:
            return None
        rest = levels[plen:]
        if len(rest) < 4 or rest[1] != "utterance":
            return None
        agent, utterance, tail = rest[0], rest[2], rest[3:]
        kind: InputKind
        seq: int | None = None
        if len(tail) == 1 and tail[0] in ("wav", "start", "end", "playback"):
            kind = tail[0]  # type: ignore[assignment]
        elif len(tail) == 2 and tail[0] == "pcm":
            if not tail[1].isascii() or not tail[1].isdigit() or len(tail[1]) > 7:
                raise SchemaError(
                    f"pcm sequence number {tail[1][:20]!r} is not an integer", field="seq"
                )
            seq = int(tail[1])
            if seq > MAX_SEQ:
                raise SchemaError(f"pcm sequence number over {MAX_SEQ}", field="seq")
            kind = "pcm"
        else:
            return None
        try:
            validate_id(agent)
        except SchemaError as exc:
            raise SchemaError(f"agent {exc.reason}", field="agent") from None
        try:
            validate_id(utterance)
        except SchemaError as exc:
            raise SchemaError(f"utterance {exc.reason}", field="utterance") from None
        return TopicMatch(kind, agent, utterance, seq)
