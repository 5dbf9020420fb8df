"""The bridge's link to the broker: one MQTT connection at a time, and the outbox.

:class:`MqttLink` connects (jittered exponential backoff), says ``online``, subscribes, hands every
message read to the bridge, and writes the outbox: the bridge's publications and the PUBACKs it
owes, in one order, so an acknowledgement follows the outcome it confirms. The outbox is bounded
(:data:`OUTBOX_LIMIT` items; when full the oldest is dropped and counted), so a broker outage
never blocks analysis or frames.

On stop, while still connected: a member of a shared group unsubscribes and finishes what it
holds (bounded by ``shutdown_drain_s``); the bridge reports what it abandons; ``offline`` and the
rest of the outbox are flushed within :data:`SHUTDOWN_FLUSH_S`; then DISCONNECT, within
:data:`SHUTDOWN_DISCONNECT_S` (docs/RELIABILITY.md says what each role's session does then).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import random
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import aiomqtt
from paho.mqtt import client as mqtt
from paho.mqtt.packettypes import PacketTypes
from paho.mqtt.properties import Properties
from paho.mqtt.reasoncodes import ReasonCode

from agent_bridge.config import BridgeConfig
from schemas import Status

log = logging.getLogger("emomorph.bridge")

#: Outbound messages held while the broker is unreachable; the oldest is dropped past this.
OUTBOX_LIMIT = 10_000
#: Longest wait for the broker's UNSUBACK when a shared member leaves, seconds.
UNSUBSCRIBE_TIMEOUT_S = 2.0
#: Shutdown bounds, so SIGTERM ends the process within about a second whatever the broker does:
#: the last messages (shutdown events, ``offline``) are written within SHUTDOWN_FLUSH_S, and the
#: DISCONNECT may take SHUTDOWN_DISCONNECT_S more.
SHUTDOWN_FLUSH_S = 0.5
SHUTDOWN_DISCONNECT_S = 0.5
#: MQTT 5 DISCONNECT reason "Disconnect with Will Message": the broker publishes our will
#: (``offline``) although we leave on purpose, used when the flush did not get it out.
DISCONNECT_WITH_WILL = 4


@dataclasses.dataclass(frozen=True)
class Outgoing:
    """A message for the broker (QoS 1)."""

    topic: str
    payload: bytes
    retain: bool = False


@dataclasses.dataclass(frozen=True)
class Ack:
    """A PUBACK owed for message ``mid`` received on connection ``connection``; written in
    order with the outbox, so it follows the outcome it confirms. Stale after a reconnect
    (the broker sends the message again with a new id)."""

    connection: int
    mid: int


class MqttLink:
    """The connection loop and the outbox; :meth:`run` returns once ``stop`` is set and the
    goodbye is done.

    Args:
        config: the bridge's settings (``[mqtt]``, the role's subscriptions).
        filters: the topic filters to subscribe to on every connection.
        on_message: called with each message read (topic, payload, and the PUBACK it is owed
            for QoS 1, to be passed back to :meth:`enqueue` once the message is handled).
        stop: set to stop.
        held_work: the tasks a leaving shared member finishes before it goes.
        abandon: on stop, reports what will not be finished (puts its events in the outbox,
            ahead of ``offline``).
        step: told when each shutdown step ends (``goodbye``, ``disconnect``).
    """

    def __init__(
        self,
        config: BridgeConfig,
        *,
        status_topic: str,
        filters: Sequence[str],
        on_message: Callable[[str, bytes, Ack | None], None],
        stop: asyncio.Event,
        held_work: Callable[[], set[asyncio.Task[None]]],
        abandon: Callable[[], None],
        step: Callable[[str], None],
    ) -> None:
        self.config = config
        self.status_topic = status_topic
        self.filters = list(filters)
        self._on_message = on_message
        self._stop = stop
        self._held_work = held_work
        self._abandon = abandon
        self._step = step
        self.connected = False
        self.ready = asyncio.Event()
        self.outbox: deque[Outgoing | Ack] = deque()
        self.dropped = 0
        self.connection = 0  # counts connections; an Ack names the one it belongs to
        self._outbox_event = asyncio.Event()

    # the outbox ---------------------------------------------------------------------------------
    def publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        """Queue a QoS 1 publication."""
        self.enqueue(Outgoing(topic, payload, retain))

    def enqueue(self, item: Outgoing | Ack) -> None:
        """Queue a publication or an owed PUBACK; the oldest item goes when the outbox is full."""
        if len(self.outbox) >= OUTBOX_LIMIT:
            # A dropped Ack only means the broker delivers that message again (a duplicate).
            self.outbox.popleft()
            self.dropped += 1
            if self.dropped % 100 == 1:
                log.warning("outbox full: dropped %d oldest messages", self.dropped)
        self.outbox.append(item)
        self._outbox_event.set()

    # the connection loop ------------------------------------------------------------------------
    async def run(self) -> None:
        cfg = self.config
        delay = cfg.mqtt.reconnect_min_s
        while not self._stop.is_set():
            try:
                async with self._client() as client:
                    self.connection += 1
                    delay = cfg.mqtt.reconnect_min_s
                    await client.publish(
                        self.status_topic, Status("online").encode(), qos=1, retain=True
                    )
                    for topic_filter in self.filters:
                        await client.subscribe(topic_filter, qos=1)
                    self.connected = True
                    log.info(
                        "connected to %s as %s (MQTT %s, role %s)",
                        cfg.mqtt.broker_url,
                        cfg.mqtt.client_id,
                        cfg.mqtt.protocol,
                        cfg.bridge.role,
                    )
                    self.ready.set()
                    await self._serve_connection(client)
                    flushed = await self._goodbye(client)
                    self._step("goodbye")
                    # aiomqtt waits up to its timeout (10 s) for the DISCONNECT to complete.
                    client.timeout = SHUTDOWN_DISCONNECT_S
                    if cfg.use_shared_subscription:
                        await end_session(client, with_will=not flushed)
                    elif not flushed and cfg.mqtt.protocol == "5":
                        await disconnect(client, with_will=True)
            except aiomqtt.MqttError as exc:
                if self.connected:
                    log.warning("broker connection lost: %s", exc)
                else:
                    log.warning("cannot reach broker %s: %s", cfg.mqtt.broker_url, exc)
            else:
                self._step("disconnect")
                return
            finally:
                self.connected = False
            if self._stop.is_set():
                break
            # Full jitter on an exponential schedule, so many bridges do not reconnect in step.
            wait = delay / 2 + random.uniform(0, delay / 2)  # noqa: S311 - not crypto
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), wait)
            delay = min(delay * 2, cfg.mqtt.reconnect_max_s)
        self._abandon()
        if self.outbox:
            log.warning(
                "stopping while disconnected: %d outbound messages not sent", len(self.outbox)
            )

    def _client(self) -> aiomqtt.Client:
        cfg = self.config
        addr = cfg.mqtt.broker
        kwargs: dict[str, Any] = {
            "hostname": addr.host,
            "port": addr.port,
            "username": cfg.mqtt.username or addr.username,
            "password": cfg.mqtt.password or addr.password,
            "identifier": cfg.mqtt.client_id,
            "will": aiomqtt.Will(self.status_topic, Status("offline").encode(), 1, True),
            "keepalive": cfg.mqtt.keepalive_s,
            "max_queued_incoming_messages": cfg.mqtt.queue,
            "timeout": 10,
        }
        if cfg.mqtt.protocol == "5":
            props = Properties(PacketTypes.CONNECT)  # type: ignore[no-untyped-call]
            props.SessionExpiryInterval = cfg.effective_session_expiry_s
            kwargs.update(protocol=aiomqtt.ProtocolVersion.V5, clean_start=False, properties=props)
        else:
            kwargs.update(protocol=aiomqtt.ProtocolVersion.V311, clean_session=False)
        if addr.tls:
            kwargs["tls_params"] = aiomqtt.TLSParameters(
                ca_certs=cfg.mqtt.ca_file, certfile=cfg.mqtt.cert_file, keyfile=cfg.mqtt.key_file
            )
            kwargs["tls_insecure"] = cfg.mqtt.tls_insecure
        client = aiomqtt.Client(**kwargs)
        # aiomqtt 2.5 has no public switch for manual acknowledgement; its paho client does.
        _paho(client).manual_ack_set(True)
        return client

    async def _serve_connection(self, client: aiomqtt.Client) -> None:
        reader: asyncio.Task[Any] = asyncio.create_task(self._read(client), name="mqtt-read")
        writer: asyncio.Task[Any] = asyncio.create_task(self._write(client), name="mqtt-write")
        stopper: asyncio.Task[Any] = asyncio.create_task(self._stop.wait(), name="mqtt-stop")
        try:
            done, _ = await asyncio.wait(
                {reader, writer, stopper}, return_when=asyncio.FIRST_COMPLETED
            )
            if done == {stopper} and self.config.use_shared_subscription:
                reader.cancel()
                await asyncio.gather(reader, return_exceptions=True)
                await self._leave_group(client)  # the writer still runs
        finally:
            for task in (reader, writer, stopper):
                task.cancel()
            await asyncio.gather(reader, writer, stopper, return_exceptions=True)
        for task in done:
            if task is not stopper and task.exception() is not None:
                raise task.exception()  # type: ignore[misc]

    async def _read(self, client: aiomqtt.Client) -> None:
        async for message in client.messages:
            self._take(message)

    def _take(self, message: aiomqtt.Message) -> None:
        payload = message.payload
        data = (
            payload
            if isinstance(payload, bytes | bytearray)
            else str(payload if payload is not None else "").encode()
        )
        ack = Ack(self.connection, message.mid) if message.qos > 0 else None
        try:
            self._on_message(str(message.topic), bytes(data), ack)
        except Exception:
            # A bug in handling one message must not take the bridge down.
            log.exception("handling a message on %r failed", str(message.topic)[:200])

    async def _leave_group(self, client: aiomqtt.Client) -> None:
        """A shared member stops: no new share, then finish what it holds (bounded)."""
        shared = [f for f in self.filters if f.startswith("$share/")]
        try:
            if shared:
                await client.unsubscribe(shared, timeout=UNSUBSCRIBE_TIMEOUT_S)
        except aiomqtt.MqttError as exc:
            log.warning("could not unsubscribe on shutdown: %s", exc)
        # Messages the broker sent before the UNSUBACK are ours to finish.
        while len(client.messages):
            self._take(await anext(aiter(client.messages)))
        work = self._held_work()
        if work:
            log.info("finishing %d utterances before leaving the group", len(work))
            await asyncio.wait(work, timeout=self.config.mqtt.shutdown_drain_s)

    async def _send(self, client: aiomqtt.Client, item: Outgoing | Ack) -> None:
        if isinstance(item, Ack):
            if item.connection == self.connection:
                _paho(client).ack(item.mid, 1)
            return
        await client.publish(item.topic, item.payload, qos=1, retain=item.retain)

    async def _write(self, client: aiomqtt.Client) -> None:
        while True:
            while self.outbox:
                await self._send_first(client)
            self._outbox_event.clear()
            await self._outbox_event.wait()

    async def _send_first(self, client: aiomqtt.Client) -> None:
        """Send the outbox's first item and drop it. A message is handed to the connection
        before the wait for its PUBACK, so one whose wait is cancelled by shutdown counts as
        sent (the connection stays up for the goodbye and writes it): sending it again would
        publish it twice. One whose connection failed, or whose wait was cancelled because the
        connection failed, stays, to go out again on the next connection."""
        item = self.outbox[0]
        try:
            await self._send(client, item)
        except asyncio.CancelledError:
            if self._stop.is_set() and self.outbox and self.outbox[0] is item:
                self.outbox.popleft()
            raise
        if self.outbox and self.outbox[0] is item:
            self.outbox.popleft()

    async def _goodbye(self, client: aiomqtt.Client) -> bool:
        """On shutdown, while still connected: report abandoned work, say offline, flush
        (within SHUTDOWN_FLUSH_S); whether all of it was written."""
        self._abandon()
        self.publish(self.status_topic, Status("offline").encode(), retain=True)
        try:
            async with asyncio.timeout(SHUTDOWN_FLUSH_S):
                while self.outbox:
                    await self._send_first(client)
        except (TimeoutError, aiomqtt.MqttError) as exc:
            log.warning("could not flush %d messages on shutdown: %r", len(self.outbox), exc)
            return False
        return True


def _paho(client: aiomqtt.Client) -> mqtt.Client:
    """The paho client inside an aiomqtt one: aiomqtt 2.5 exposes neither manual PUBACKs nor
    DISCONNECT properties, which the delivery rules need."""
    return client._client


async def end_session(client: aiomqtt.Client, *, with_will: bool = False) -> None:
    """DISCONNECT with session expiry 0 (MQTT 5, section 3.14.2.2.2): the broker drops this
    session now, so a shared group stops giving it a share."""
    props = Properties(PacketTypes.DISCONNECT)  # type: ignore[no-untyped-call]
    props.SessionExpiryInterval = 0
    await disconnect(client, with_will=with_will, properties=props)


async def disconnect(
    client: aiomqtt.Client, *, with_will: bool, properties: Properties | None = None
) -> None:
    """DISCONNECT now, waiting at most SHUTDOWN_DISCONNECT_S; ``with_will`` asks the broker to
    publish the will (``offline``) anyway, for when the flush did not get it out."""
    reason = (
        ReasonCode(PacketTypes.DISCONNECT, identifier=DISCONNECT_WITH_WILL) if with_will else None
    )
    paho = _paho(client)
    if paho.disconnect(reasoncode=reason, properties=properties) != mqtt.MQTT_ERR_SUCCESS:
        return
    with contextlib.suppress(TimeoutError):
        await asyncio.wait_for(asyncio.shield(client._disconnected), SHUTDOWN_DISCONNECT_S)
