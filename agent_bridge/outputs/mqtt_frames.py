"""Frames over MQTT (``emomorph serve --mqtt-frames``; docs/outputs/MQTT_FRAMES.md): each tick,
one :class:`schemas.frames.MqttFrame` per agent on ``{prefix}/{agent}/frames`` (QoS 0), after
the agent's retained :class:`schemas.frames.MqttRig` on ``{prefix}/{agent}/rig`` (QoS 1). The
broker does the fan-out, so the bridge's cost does not grow with viewers: a broker's
MQTT-over-WebSocket listener serves the viewer (``/?mqtt=ws://HOST:PORT``) directly.

Rules this file keeps:
- the output has its own MQTT connection (client id ``{client_id}-frames``, clean session, no
  will), so a broker slow to take frames never delays the bridge's own messages, and the other
  way round;
- :meth:`MqttFramesOutput.consume` only encodes and parks the frame, at most
  :data:`PENDING_PER_AGENT` per agent. A frame pushed out by newer ones (``frames_replaced``),
  produced while disconnected (``frames_offline``) or past the batches in flight
  (``frames_unconfirmed``) is dropped and counted; a tick's frames go to paho together and are
  confirmed in their own task, at most :data:`MAX_BATCHES_IN_FLIGHT` ticks at once; paho holds
  at most :data:`PAHO_QUEUE` messages, so nothing grows behind a slow broker;
- rigs are published when an agent first appears and again after every (re)connect, because a
  broker without persistence forgets retained messages when it restarts.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import aiomqtt
import paho.mqtt.client as mqtt

from agent_bridge.config import (
    BridgeConfig,
    check_agents,
    check_profile,
    register_output_settings,
)
from agent_bridge.errors import ConfigError
from agent_bridge.outputs.base import Frame, RigLike
from schemas import SentenceAnalysis, Topics
from schemas.frames import MqttFrame, MqttRig

if TYPE_CHECKING:
    from agent_bridge.outputs import OutputContext

log = logging.getLogger("emomorph.outputs.mqtt_frames")

#: Messages paho may hold unsent for this connection; past it a publish fails and is counted.
PAHO_QUEUE = 1000
#: Agents whose rig message is kept (the hub bounds agents too; this bounds this output alone).
MAX_AGENTS = 4096
QUEUE_FULL = mqtt.MQTT_ERR_QUEUE_SIZE
#: Ticks whose frames may be written but not yet confirmed by paho at once.
MAX_BATCHES_IN_FLIGHT = 32
#: Frames of one agent waiting for the sender (a ticker catching up makes several at once; each
#: carries its own time, so a viewer's playout buffer can use them all). Past it the oldest goes.
PENDING_PER_AGENT = 8
#: Longest wait for a rig's PUBACK, seconds.
RIG_TIMEOUT_S = 5.0
#: Shortest interval between two log lines about the connection, seconds.
LOG_EVERY_S = 60.0


@dataclass(frozen=True)
class MqttFramesSettings:
    """``[outputs.mqtt]``.

    Attributes:
        enabled: publish frames (``--mqtt-frames``).
        agents: agents published; empty: every agent.
        profile: rig profile of the published weights.
        reconnect_min_s / reconnect_max_s: jittered exponential backoff bounds.
    """

    enabled: bool = False
    agents: tuple[str, ...] = ()
    profile: str = "emotion"
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 30.0

    def __post_init__(self) -> None:
        check_agents(self.agents, "outputs.mqtt.agents")
        check_profile(self.profile, "outputs.mqtt.profile")
        if not 0.0 < self.reconnect_min_s <= self.reconnect_max_s:
            raise ConfigError("outputs.mqtt: need 0 < reconnect_min_s <= reconnect_max_s")


class MqttFramesOutput:
    """Publishes each wanted agent's frames on its own MQTT connection.

    Args:
        settings: agents, profile, backoff.
        rig: the rig of ``settings.profile`` (shared with other outputs).
        fps: frame rate, for the rig message.
        topics: topic builder (the bridge's prefix).
        connect: returns a new, not yet entered, ``aiomqtt.Client`` for this output.
    """

    name = "mqtt"

    def __init__(
        self,
        settings: MqttFramesSettings,
        rig: RigLike,
        fps: float,
        topics: Topics,
        connect: Callable[[], aiomqtt.Client],
    ) -> None:
        self.settings = settings
        self.rig = rig
        self.fps = fps
        self.topics = topics
        self._connect = connect
        self._agents = frozenset(settings.agents) or None
        self._targets = tuple(rig.targets)
        self._rig_messages: dict[str, MqttRig] = {}
        self._rig_due: set[str] = set()
        self._pending: dict[str, list[bytes]] = {}
        self._wake = asyncio.Event()
        self._stop = asyncio.Event()
        self._task: asyncio.Task[None] | None = None
        self.connected = False
        self.frames = 0
        self.frames_sent = 0
        self.frames_replaced = 0
        self.frames_offline = 0
        self.frames_unconfirmed = 0
        self.rigs_sent = 0
        self.publish_failures = 0
        self.connects = 0
        self._last_log: float | None = None
        self._lost: aiomqtt.MqttError | None = None

    def wants(self, agent: str) -> bool:
        return self._agents is None or agent in self._agents

    def watchers(self, agent: str) -> int:
        return 0  # the broker's subscribers are not known here

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Not published by this output (the bridge publishes ``emotion`` itself)."""

    def consume(self, frames: Sequence[Frame]) -> None:
        """Encode this tick's frames and park them for the sender; never blocks."""
        for frame in frames:
            agent = frame.agent
            if not self.wants(agent):
                continue
            rig = self._rig_messages.get(agent)
            if rig is None:
                rig = self._new_rig(agent)
            weights = tuple(frame.weights(self.rig))
            payload = MqttFrame(rig.rig, frame.seq, frame.t, frame.utterance, weights).encode()
            self.frames += 1
            if not self.connected:
                self.frames_offline += 1
                continue
            queue = self._pending.get(agent)
            if queue is None:
                self._pending[agent] = [payload]
            else:
                if len(queue) >= PENDING_PER_AGENT:
                    del queue[0]  # the sender is far behind: the oldest frame goes
                    self.frames_replaced += 1
                queue.append(payload)
        if self._pending or self._rig_due:
            self._wake.set()

    def _new_rig(self, agent: str) -> MqttRig:
        if len(self._rig_messages) >= MAX_AGENTS:  # forget the oldest agent's rig
            oldest = next(iter(self._rig_messages))
            del self._rig_messages[oldest]
            self._rig_due.discard(oldest)
        rig = MqttRig.build(agent, self.settings.profile, self.fps, self._targets)
        self._rig_messages[agent] = rig
        self._rig_due.add(agent)
        return rig

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "frames_sent": self.frames_sent,
            "frames_replaced": self.frames_replaced,
            "frames_offline": self.frames_offline,
            "frames_unconfirmed": self.frames_unconfirmed,
            "rigs_sent": self.rigs_sent,
            "publish_failures": self.publish_failures,
            "connects": self.connects,
            "connected": int(self.connected),
        }

    async def start(self) -> None:
        self._task = asyncio.create_task(self._run(), name="mqtt-frames")

    async def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None

    # the sender -------------------------------------------------------------------------------
    async def _run(self) -> None:
        delay = self.settings.reconnect_min_s
        while not self._stop.is_set():
            try:
                async with self._connect() as client:
                    self.connects += 1
                    delay = self.settings.reconnect_min_s
                    self._pending.clear()
                    self._rig_due.update(self._rig_messages)
                    self.connected = True
                    log.info("mqtt frames: connected")
                    await self._send(client)
            except aiomqtt.MqttError as exc:
                self._say(f"broker unreachable: {exc}")
            finally:
                self.connected = False
            if self._stop.is_set():
                return
            await asyncio.sleep(delay * (0.75 + 0.5 * random.random()))  # noqa: S311 - jitter
            delay = min(delay * 2.0, self.settings.reconnect_max_s)

    async def _send(self, client: aiomqtt.Client) -> None:
        # Each tick's batch is handed to paho at once and its confirmations awaited in a task of
        # its own, so a tick never waits for the previous one's writes; at most
        # MAX_BATCHES_IN_FLIGHT are outstanding, past that a batch is dropped (counted).
        inflight: set[asyncio.Task[None]] = set()
        self._lost = None
        try:
            while not self._stop.is_set():
                await self._wake.wait()
                self._wake.clear()
                if self._lost is not None:
                    raise self._lost
                for agent in list(self._rig_due):
                    self._rig_due.discard(agent)
                    rig = self._rig_messages.get(agent)
                    if rig is not None:
                        await client.publish(
                            self.topics.rig(agent),
                            rig.encode(),
                            qos=1,
                            retain=True,
                            timeout=RIG_TIMEOUT_S,
                        )
                        self.rigs_sent += 1
                batch, self._pending = self._pending, {}
                if not batch:
                    continue
                if len(inflight) >= MAX_BATCHES_IN_FLIGHT:
                    self.frames_unconfirmed += sum(len(p) for p in batch.values())
                    continue
                task = asyncio.create_task(self._publish(client, batch), name="mqtt-frames-batch")
                inflight.add(task)
                task.add_done_callback(inflight.discard)
        finally:
            for task in inflight:
                task.cancel()

    async def _publish(self, client: aiomqtt.Client, batch: dict[str, list[bytes]]) -> None:
        results = await asyncio.gather(
            *(
                client.publish(self.topics.frames(a), p, qos=0)
                for a, payloads in batch.items()
                for p in payloads
            ),
            return_exceptions=True,
        )
        for result in results:
            if result is None:
                self.frames_sent += 1
            elif (
                isinstance(result, aiomqtt.MqttCodeError) and result.rc == mqtt.MQTT_ERR_QUEUE_SIZE
            ):
                self.publish_failures += 1  # paho's queue is full: this frame is dropped
                self._say(f"frame not queued: {result}")
            elif isinstance(result, aiomqtt.MqttError):
                self.publish_failures += 1
                self._lost = result  # the connection is gone: the sender reconnects
                self._wake.set()
            elif isinstance(result, BaseException):
                raise result

    def _say(self, message: str) -> None:
        # Connection trouble is said at most once a minute.
        now = time.monotonic()
        if self._last_log is None or now - self._last_log >= LOG_EVERY_S:
            log.info("mqtt frames: %s", message)
            self._last_log = now


def frames_client(config: BridgeConfig) -> aiomqtt.Client:
    """A client for this output on the bridge's broker: same address, credentials and TLS,
    client id ``{client_id}-frames``, a clean session (frames are never worth keeping) and no
    will (the bridge's own connection carries its status)."""
    addr = config.mqtt.broker
    kwargs: dict[str, object] = {}
    if addr.tls:
        kwargs["tls_params"] = aiomqtt.TLSParameters(
            ca_certs=config.mqtt.ca_file,
            certfile=config.mqtt.cert_file,
            keyfile=config.mqtt.key_file,
        )
        kwargs["tls_insecure"] = config.mqtt.tls_insecure
    protocol = (
        aiomqtt.ProtocolVersion.V5 if config.mqtt.protocol == "5" else aiomqtt.ProtocolVersion.V311
    )
    return aiomqtt.Client(
        addr.host,
        addr.port,
        username=config.mqtt.username or addr.username,
        password=config.mqtt.password or addr.password,
        identifier=f"{config.mqtt.client_id}-frames"[:64],
        protocol=protocol,
        keepalive=config.mqtt.keepalive_s,
        max_queued_outgoing_messages=PAHO_QUEUE,
        timeout=10,
        **kwargs,  # type: ignore[arg-type]
    )


register_output_settings("mqtt", MqttFramesSettings)


def settings_from(config: BridgeConfig) -> MqttFramesSettings:
    """The MQTT-frames settings of the bridge's configuration (``[outputs.mqtt]``)."""
    return config.outputs.get(MqttFramesSettings)


def build(context: OutputContext) -> MqttFramesOutput | None:
    """The MQTT-frames output, when on (``--mqtt-frames``, ``[outputs.mqtt] enabled``)."""
    config = context.config
    settings = settings_from(config)
    if not settings.enabled:
        return None
    rig = context.rigs.rig(settings.profile)
    return MqttFramesOutput(
        settings,
        rig,
        config.animation.fps,
        Topics(config.mqtt.prefix),
        lambda: frames_client(config),
    )
