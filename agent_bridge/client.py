"""A small asyncio client for dialogue systems and their tests.

Example::

    async with BridgeClient("mqtt://127.0.0.1:1883", "robot") as bridge:
        speech = await bridge.speak(wav_bytes)          # waits for the analysis
        for s in speech.analysis.sentences:
            print(s.index, s.magnitudes)
        async for frame in bridge.frames("http://127.0.0.1:8765", profile="arkit"):
            ...

:meth:`BridgeClient.speak` publishes the WAV on ``eca/{agent}/utterance/{id}/wav`` (and, when
``playback_at`` is given, the playback event) and resolves when the bridge's ``analysis`` for that
id arrives, or raises :class:`BridgeClientError` with the bridge's error code.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
import uuid
from collections.abc import AsyncIterator, Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any
from urllib.parse import quote, urlsplit

import aiomqtt
import websockets

from agent_bridge.config import parse_broker_url
from agent_bridge.errors import BridgeError
from schemas import (
    DEFAULT_PREFIX,
    Analysis,
    ErrorEvent,
    FrameMessage,
    HelloMessage,
    Magnitudes,
    Playback,
    RigMessage,
    SchemaError,
    SentenceAnalysis,
    Topics,
    parse_json,
)


class BridgeClientError(BridgeError):
    """The bridge rejected an utterance; ``code`` is one of :data:`schemas.ERROR_CODES`."""

    def __init__(self, code: str, message: str) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message


@dataclass(frozen=True)
class Speech:
    """What the bridge made of one utterance; iterating gives its sentences
    (:class:`schemas.SentenceAnalysis`: ``index``, ``start``, ``end``, ``magnitudes``).

    Attributes:
        utterance: its id.
        magnitudes: per sentence, in order.
        analysis: the full analysis (spans, envelope, model id, start time).
        latency_s: from the last byte published to the analysis received, seconds.
    """

    utterance: str
    magnitudes: tuple[Magnitudes, ...]
    analysis: Analysis
    latency_s: float

    @property
    def sentences(self) -> tuple[SentenceAnalysis, ...]:
        return self.analysis.sentences

    def __iter__(self) -> Iterator[SentenceAnalysis]:
        return iter(self.analysis.sentences)

    def __len__(self) -> int:
        return len(self.analysis.sentences)


class BridgeClient:
    """Talks to a running bridge through the broker.

    Args:
        broker_url: ``mqtt://HOST:PORT`` (or ``mqtts://``).
        agent: the agent id to speak as.
        prefix: topic prefix of the bridge.
        protocol: ``5`` or ``3.1.1``.
        timeout_s: how long :meth:`speak` waits for the analysis.
    """

    def __init__(
        self,
        broker_url: str,
        agent: str,
        *,
        prefix: str = DEFAULT_PREFIX,
        protocol: str = "5",
        timeout_s: float = 30.0,
    ) -> None:
        self.address = parse_broker_url(broker_url)
        self.agent = agent
        self.topics = Topics(prefix)
        self.protocol = protocol
        self.timeout_s = timeout_s
        self.rig: RigMessage | None = None
        self._client: aiomqtt.Client | None = None
        self._reader: asyncio.Task[None] | None = None
        self._waiting: dict[str, asyncio.Future[Analysis]] = {}

    async def __aenter__(self) -> BridgeClient:
        addr = self.address
        self._client = aiomqtt.Client(
            addr.host,
            addr.port,
            username=addr.username,
            password=addr.password,
            identifier=f"emomorph-client-{uuid.uuid4().hex[:10]}",
            protocol=aiomqtt.ProtocolVersion.V5
            if self.protocol == "5"
            else aiomqtt.ProtocolVersion.V311,
            tls_params=aiomqtt.TLSParameters() if addr.tls else None,
        )
        await self._client.__aenter__()
        await self._client.subscribe(self.topics.analysis(self.agent), qos=1)
        await self._client.subscribe(self.topics.error(self.agent), qos=1)
        self._reader = asyncio.create_task(self._read(self._client), name="bridge-client-read")
        return self

    async def __aexit__(
        self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None
    ) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._reader
        if self._client is not None:
            await self._client.__aexit__(et, ev, tb)
        for fut in self._waiting.values():
            if not fut.done():
                fut.cancel()

    async def _read(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            payload = message.payload
            data = bytes(payload) if isinstance(payload, bytes | bytearray) else b""
            match = self.topics.parse_output(str(message.topic))
            kind = match.kind if match is not None else None
            try:
                if kind == "analysis":
                    analysis = Analysis.decode(data)
                    fut = self._waiting.get(analysis.utterance)
                    if fut is not None and not fut.done():
                        fut.set_result(analysis)
                elif kind == "error":
                    event = ErrorEvent.decode(data)
                    fut = self._waiting.get(event.utterance or "")
                    if fut is not None and not fut.done():
                        fut.set_exception(BridgeClientError(event.code, event.message))
            except SchemaError:
                continue

    async def speak(
        self, wav: bytes, *, utterance: str | None = None, playback_at: float | None = None
    ) -> Speech:
        """Publish one utterance and wait for its analysis.

        Args:
            wav: the utterance as WAV bytes.
            utterance: its id (a fresh one when ``None``).
            playback_at: when the agent starts playing it, seconds since the epoch; frames
                follow this time.

        Raises:
            BridgeClientError: the bridge rejected it.
            TimeoutError: no answer within ``timeout_s``.
        """
        if self._client is None:
            raise RuntimeError("use BridgeClient in 'async with'")
        uid = utterance or uuid.uuid4().hex[:16]
        fut: asyncio.Future[Analysis] = asyncio.get_running_loop().create_future()
        self._waiting[uid] = fut
        try:
            if playback_at is not None:
                await self._client.publish(
                    self.topics.playback(self.agent, uid), Playback(playback_at).encode(), qos=1
                )
            await self._client.publish(self.topics.wav(self.agent, uid), wav, qos=1)
            sent = time.perf_counter()
            async with asyncio.timeout(self.timeout_s):
                analysis = await fut
        finally:
            self._waiting.pop(uid, None)
        return Speech(
            uid,
            tuple(s.magnitudes for s in analysis.sentences),
            analysis,
            time.perf_counter() - sent,
        )

    async def frames(
        self,
        url: str,
        *,
        profile: str = "emotion",
        targets: list[str] | None = None,
        token: str | None = None,
    ) -> AsyncIterator[FrameMessage]:
        """Frames for this agent from a bridge's WebSocket, forever (break to stop).

        Args:
            url: the bridge's HTTP base (``http://127.0.0.1:8765``).
            profile: rig profile.
            targets: your mesh's morph-target names; the bridge retargets to them.
            token: the bridge's token, when it has one.

        The current rig is kept in :attr:`rig` (weights come in its ``targets`` order).
        """
        parts = urlsplit(url)
        scheme = "wss" if parts.scheme == "https" else "ws"
        query = f"profile={quote(profile)}" + (f"&token={quote(token)}" if token else "")
        ws_url = f"{scheme}://{parts.netloc}/ws/{quote(self.agent, safe='')}?{query}"
        async with websockets.connect(ws_url, compression=None) as ws:
            if targets is not None:
                await ws.send(HelloMessage(tuple(targets)).encode().decode())
            async for text in ws:
                if isinstance(text, bytes):
                    continue
                obj: Any = parse_json(text)
                kind = obj.get("type") if isinstance(obj, dict) else None
                if kind == "frame":
                    yield FrameMessage.from_json(obj)
                elif kind == "rig":
                    self.rig = RigMessage.from_json(obj)
