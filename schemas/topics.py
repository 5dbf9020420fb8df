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
#: Topic prefix when none is configured.
DEFAULT_PREFIX = "eca"
#: The level under the prefix that holds a bridge's own topics (``{prefix}/_bridge/{id}/...``).
BRIDGE_LEVEL = "_bridge"

InputKind = Literal["wav", "start", "pcm", "end", "playback"]
OutputKind = Literal["emotion", "emotionml", "analysis", "error"]
OUTPUT_KINDS: tuple[OutputKind, ...] = ("emotion", "emotionml", "analysis", "error")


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


@dataclass(frozen=True)
class OutputMatch:
    """A parsed output topic, ``{prefix}/{agent}/{kind}``.

    Attributes:
        kind: ``emotion``, ``emotionml``, ``analysis`` or ``error``.
        agent: the agent id as it stands in the topic (not validated: outputs are ours).
    """

    kind: OutputKind
    agent: str


class Topics:
    """Topic builder and parser for one prefix (default ``eca``): the only place that knows how
    emomorph's topics are spelt.

    Example:
        >>> t = Topics("eca")
        >>> t.wav("robot", "u1")
        'eca/robot/utterance/u1/wav'
    """

    def __init__(self, prefix: str = DEFAULT_PREFIX) -> None:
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
        return f"{self.prefix}/{BRIDGE_LEVEL}/{validate_id(bridge_id)}/status"

    def bridge_error(self, bridge_id: str) -> str:
        """The bridge's own error topic, for rejections whose agent id cannot be a topic level."""
        return f"{self.prefix}/{BRIDGE_LEVEL}/{validate_id(bridge_id)}/error"

    def error_for(self, agent: str | None, bridge_id: str) -> str:
        """Where a rejection about ``agent`` goes: ``{prefix}/{agent}/error``, or
        :meth:`bridge_error` when the agent is unknown or its id cannot be a topic level."""
        if agent is not None:
            try:
                return self.error(agent)
            except SchemaError:
                pass
        return self.bridge_error(bridge_id)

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

    def output_filter(self, kind: OutputKind, agent: str | None = None) -> str:
        """``{prefix}/{agent}/{kind}``, every agent (``+``) when ``agent`` is ``None``."""
        return f"{self.prefix}/{'+' if agent is None else validate_id(agent)}/{kind}"

    # parsing ----------------------------------------------------------------------------------
    def parse_output(self, topic: str) -> OutputMatch | None:
        """``{prefix}/{agent}/{emotion|emotionml|analysis|error}`` to its kind and agent, else
        ``None`` (input topics, the bridge's own topics, other prefixes)."""
        head = f"{self.prefix}/"
        if not topic.startswith(head):
            return None
        agent, sep, kind = topic[len(head) :].partition("/")
        if not sep or not agent or kind not in OUTPUT_KINDS:
            return None
        return OutputMatch(kind, agent)

    def is_analysis(self, topic: str) -> bool:
        """Whether ``topic`` is ``{prefix}/{agent}/analysis`` (another bridge's analysis)."""
        match = self.parse_output(topic)
        return match is not None and match.kind == "analysis"

    def raw_ids(self, topic: str) -> tuple[str | None, str | None]:
        """The agent and utterance levels of an input topic as given (not validated), for naming
        them in the error about a topic that :meth:`parse` rejected."""
        levels = topic.split("/")
        if self._is_hermes(levels):
            return levels[2], levels[4]
        rest = levels[len(self.prefix.split("/")) :]
        agent = rest[0] if rest else None
        utterance = rest[2] if len(rest) > 2 else None
        return agent, utterance

    @staticmethod
    def _is_hermes(levels: list[str]) -> bool:
        return (
            len(levels) == 5
            and levels[0] == "hermes"
            and levels[1] == "audioServer"
            and levels[3] == "playBytes"
        )

    def parse(self, topic: str) -> TopicMatch | None:
        """Parse an input topic.

        Returns:
            the match, or ``None`` when the topic is not an emomorph input topic (the caller
            ignores it).

        Raises:
            SchemaError: the topic is ours but an id or the sequence number is invalid.
        """
        levels = topic.split("/")
        if self._is_hermes(levels):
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
