"""Small bounded containers with stated drop policies; pure, no clock.

- :class:`AudioCache`: the last N utterances' WAV per agent and a byte bound in all; the oldest
  utterance is evicted first.
- :class:`BoundedMap`: insertion-ordered map that forgets its oldest key past a size.
- :class:`AdmissionCounter`: utterances admitted for analysis, per agent and in all; admission
  beyond a bound is refused (the caller reports ``overloaded``: never a silent drop).
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Generic, TypeVar

K = TypeVar("K")
V = TypeVar("V")


class BoundedMap(Generic[K, V]):
    """A dict that keeps at most ``limit`` keys; putting one more evicts the oldest."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._items: OrderedDict[K, V] = OrderedDict()

    def put(self, key: K, value: V) -> None:
        self._items[key] = value
        self._items.move_to_end(key)
        while len(self._items) > self.limit:
            self._items.popitem(last=False)

    def get(self, key: K) -> V | None:
        return self._items.get(key)

    def pop(self, key: K) -> V | None:
        return self._items.pop(key, None)

    def __contains__(self, key: object) -> bool:
        return key in self._items

    def __len__(self) -> int:
        return len(self._items)


class AudioCache:
    """Recent utterance audio, for the viewer's audio option.

    Args:
        per_agent: utterances kept per agent (oldest evicted first).
        max_bytes: bytes kept in all (oldest utterance of any agent evicted first).
    """

    def __init__(self, *, per_agent: int, max_bytes: int) -> None:
        self.per_agent = per_agent
        self.max_bytes = max_bytes
        self._order: OrderedDict[tuple[str, str], bytes] = OrderedDict()
        self._bytes = 0

    @property
    def size_bytes(self) -> int:
        return self._bytes

    def put(self, agent: str, utterance: str, wav: bytes) -> None:
        """Keep ``wav``; a WAV larger than ``max_bytes`` is not kept."""
        key = (agent, utterance)
        old = self._order.pop(key, None)
        if old is not None:
            self._bytes -= len(old)
        if len(wav) > self.max_bytes:
            return
        self._order[key] = wav
        self._bytes += len(wav)
        mine = [k for k in self._order if k[0] == agent]
        for stale in mine[: -self.per_agent]:
            self._bytes -= len(self._order.pop(stale))
        while self._bytes > self.max_bytes:
            _, evicted = self._order.popitem(last=False)
            self._bytes -= len(evicted)

    def get(self, agent: str, utterance: str) -> bytes | None:
        return self._order.get((agent, utterance))

    def utterances(self, agent: str) -> list[str]:
        """Cached utterance ids of ``agent``, oldest first."""
        return [u for a, u in self._order if a == agent]


class AdmissionCounter:
    """Counts utterances waiting for or in analysis.

    Args:
        per_agent: most admitted utterances of one agent.
        total: most admitted utterances in all.
    """

    def __init__(self, *, per_agent: int, total: int) -> None:
        self.per_agent_limit = per_agent
        self.total_limit = total
        self._per_agent: dict[str, int] = {}
        self.total = 0

    def try_admit(self, agent: str) -> str | None:
        """Admit one utterance of ``agent``; returns ``None``, or why it was refused."""
        if self.total >= self.total_limit:
            return f"analysis queue is full ({self.total_limit} utterances in all)"
        if self._per_agent.get(agent, 0) >= self.per_agent_limit:
            return f"analysis queue of this agent is full ({self.per_agent_limit} utterances)"
        self._per_agent[agent] = self._per_agent.get(agent, 0) + 1
        self.total += 1
        return None

    def release(self, agent: str) -> None:
        """One admitted utterance of ``agent`` is done (analysed, failed or abandoned)."""
        left = self._per_agent.get(agent, 0) - 1
        if left < 0:
            raise RuntimeError(f"release without admit for agent {agent!r}")  # a bug
        if left:
            self._per_agent[agent] = left
        else:
            del self._per_agent[agent]
        self.total -= 1

    def depths(self) -> dict[str, int]:
        """Admitted utterances per agent."""
        return dict(self._per_agent)
