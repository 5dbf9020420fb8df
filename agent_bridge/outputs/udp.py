"""What the datagram outputs (VMC, Live Link) share: their settings, the output that sends one
packet per wanted agent's frame to every target, and the target whose sends never block nor raise.

A new UDP protocol is one module: settings (a subclass of :class:`UdpSettings` naming its section
and default port), an output (a subclass of :class:`UdpOutput` with a ``name`` and
:meth:`UdpOutput.encode`) and its ``build``.

Rules this file keeps:
- a send is one ``send()`` on a non-blocking, connected datagram socket: it copies the packet into
  the kernel or fails at once, so a target costs the ticker the same whether it is listening,
  gone or unreachable;
- a failure (no route, ICMP port unreachable reported on the connected socket, a full socket
  buffer) is counted and logged at most once per :data:`LOG_EVERY_S` per target, with the count
  since the last line, and never raised;
- the address is resolved once, off the event loop, in :meth:`UdpTarget.open`;
- a tick is encoded whole (:meth:`UdpOutput.encode_batch`: one numpy pass over its frames in
  VMC and Live Link) and may be encoded ahead of its due time (:meth:`UdpOutput.stage`), so that
  at the due time only the sends are left.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import ClassVar

from agent_bridge.config import check_agents, parse_target
from agent_bridge.outputs.base import Frame, FrameBatch
from schemas import SentenceAnalysis

log = logging.getLogger("emomorph.outputs.udp")

#: Shortest interval between two log lines about failed sends to one target, seconds.
LOG_EVERY_S = 60.0
#: Kernel send buffer asked for each target: about two seconds of 100 agents' VMC bundles, so a
#: burst of catch-up frames is absorbed instead of failing.
SEND_BUFFER_BYTES = 1 << 20


class UdpTarget:
    """A connected, non-blocking UDP socket to ``host:port``.

    Args:
        host: name or address of the receiver.
        port: its UDP port.
        label: names the target in log lines (``vmc 127.0.0.1:39539``).
        clock: monotonic seconds, for the log rate limit.

    Call :meth:`open` (async: it resolves the name) before :meth:`send`; :meth:`close` at the end.
    """

    def __init__(
        self,
        host: str,
        port: int,
        *,
        label: str,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.host = host
        self.port = port
        self.label = label
        self._clock = clock
        self._sock: socket.socket | None = None
        self.sent = 0
        self.failed = 0
        self.bytes_sent = 0
        self._failed_unlogged = 0
        self._last_log: float | None = None

    async def open(self) -> None:
        """Resolve the address and connect the socket (UDP: no packet is sent).

        Raises:
            OSError: the name does not resolve (a configuration error, reported at start).
        """
        loop = asyncio.get_running_loop()
        infos = await loop.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)
        family, kind, proto, _name, address = infos[0]
        sock = socket.socket(family, kind, proto)
        sock.setblocking(False)
        try:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            sock.connect(address)
        except OSError as exc:
            # A target with no route at all still opens: its sends fail and are counted.
            self._failure(exc)
        self._sock = sock

    def send(self, packet: bytes) -> bool:
        """Send one datagram; False (counted, logged at most once a minute) when it failed."""
        sock = self._sock
        if sock is None:
            self.failed += 1
            return False
        try:
            sock.send(packet)
        except OSError as exc:  # BlockingIOError, ConnectionRefusedError, no route ...
            self._failure(exc)
            return False
        self.sent += 1
        self.bytes_sent += len(packet)
        return True

    def send_many(self, packets: Sequence[bytes | memoryview]) -> int:
        """:meth:`send` each packet in order; returns how many went (the rest are counted and
        logged as :meth:`send` does)."""
        sock = self._sock
        if sock is None:
            self.failed += len(packets)
            return 0
        send = sock.send
        sent = size = 0
        for packet in packets:
            try:
                send(packet)
            except OSError as exc:  # BlockingIOError, ConnectionRefusedError, no route ...
                self._failure(exc)
                continue
            sent += 1
            size += len(packet)
        self.sent += sent
        self.bytes_sent += size
        return sent

    def _failure(self, exc: OSError) -> None:
        self.failed += 1
        self._failed_unlogged += 1
        now = self._clock()
        if self._last_log is None or now - self._last_log >= LOG_EVERY_S:
            log.warning(
                "%s: %d send(s) failed since the last report, latest: %s",
                self.label,
                self._failed_unlogged,
                f"{type(exc).__name__}: {exc}"[:200],
            )
            self._last_log = now
            self._failed_unlogged = 0

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


@dataclass(frozen=True)
class UdpSettings:
    """``[outputs.NAME]`` of a datagram output: where packets go and whose.

    Attributes:
        targets: receivers, ``HOST[:PORT]`` each (:attr:`DEFAULT_PORT` when left out).
        agents: agents sent to every target; empty: every agent.
    """

    #: The settings' section (``outputs.vmc``), named in configuration errors.
    SECTION: ClassVar[str] = "outputs.udp"
    #: The port of a target given without one.
    DEFAULT_PORT: ClassVar[int] = 0

    targets: tuple[str, ...] = ()
    agents: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        self.addresses()
        check_agents(self.agents, f"{self.SECTION}.agents")

    def addresses(self) -> list[tuple[str, int]]:
        """``targets`` as (host, port) pairs.

        Raises:
            ConfigError: a target is malformed.
        """
        setting = f"{self.SECTION}.targets"
        return [parse_target(t, self.DEFAULT_PORT, setting=setting) for t in self.targets]


class UdpOutput:
    """Sends each wanted agent's frame as one packet (:meth:`encode`) to every target.

    Args:
        settings: targets and agents.
    """

    #: The output's name (its settings' key and its counters' in ``/healthz``).
    name: str = "udp"

    def __init__(self, settings: UdpSettings) -> None:
        self._agents = frozenset(settings.agents) or None
        self.targets = [
            UdpTarget(host, port, label=f"{self.name} {host}:{port}")
            for host, port in settings.addresses()
        ]
        #: Packets encoded (one per agent-frame), since start.
        self.frames = 0

    def encode(self, frame: Frame) -> bytes:
        """The packet of one frame (pure)."""
        raise NotImplementedError

    def encode_batch(self, frames: FrameBatch) -> Sequence[bytes | memoryview]:
        """The packets of a tick's frames, in their order (pure): :meth:`encode` of each, or the
        same bytes in fewer steps."""
        return [self.encode(frame) for frame in frames]

    def wants(self, agent: str) -> bool:
        return self._agents is None or agent in self._agents

    def watchers(self, agent: str) -> int:
        return 0  # fixed receivers: they keep no idle agent alive

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Not sent over UDP."""

    def consume(self, frames: Sequence[Frame]) -> None:
        """Encode and send this tick's frames; never blocks, never raises for the network."""
        self.stage(frames)()

    def stage(self, frames: Sequence[Frame]) -> Callable[[], None]:
        """Encode this tick's frames (of the agents it sends); the call returned sends them to
        every target, never blocking, never raising for the network."""
        agents = self._agents
        batch = frames if isinstance(frames, FrameBatch) else FrameBatch(frames)
        if agents is not None and any(f.agent not in agents for f in batch):
            batch = batch.subset([i for i, f in enumerate(batch) if f.agent in agents])
        packets = self.encode_batch(batch) if len(batch) else []
        self.frames += len(packets)
        targets = self.targets

        def send() -> None:
            for target in targets:
                target.send_many(packets)

        return send

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "packets_sent": sum(t.sent for t in self.targets),
            "send_failures": sum(t.failed for t in self.targets),
        }

    async def start(self) -> None:
        for target in self.targets:
            await target.open()

    async def close(self) -> None:
        for target in self.targets:
            target.close()
