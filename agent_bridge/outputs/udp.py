"""One UDP target for the datagram outputs (VMC, Live Link): sends that never block nor raise.

Rules this file keeps:
- a send is one ``send()`` on a non-blocking, connected datagram socket: it copies the packet into
  the kernel or fails at once, so a target costs the ticker the same whether it is listening,
  gone or unreachable;
- a failure (no route, ICMP port unreachable reported on the connected socket, a full socket
  buffer) is counted and logged at most once per :data:`LOG_EVERY_S` per target, with the count
  since the last line, and never raised;
- the address is resolved once, off the event loop, in :meth:`UdpTarget.open`.
"""

from __future__ import annotations

import asyncio
import logging
import socket
import time
from collections.abc import Callable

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
