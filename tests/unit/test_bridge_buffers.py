"""Bounded containers: audio cache eviction, admission limits, bounded maps."""

from __future__ import annotations

import pytest

from agent_bridge.core.buffers import AdmissionCounter, AudioCache, BoundedMap


def test_audio_cache_keeps_last_n_per_agent() -> None:
    """Only the newest N utterances of an agent are kept."""
    cache = AudioCache(per_agent=2, max_bytes=1000)
    for i in range(4):
        cache.put("a", f"u{i}", b"x" * 10)
    cache.put("b", "v", b"y" * 10)
    assert cache.utterances("a") == ["u2", "u3"]
    assert cache.get("a", "u0") is None
    assert cache.get("b", "v") == b"y" * 10
    assert cache.size_bytes == 30


def test_audio_cache_byte_bound_evicts_oldest() -> None:
    """Past the byte bound the oldest utterance of any agent goes; oversize is not kept."""
    cache = AudioCache(per_agent=10, max_bytes=25)
    cache.put("a", "1", b"x" * 10)
    cache.put("b", "2", b"x" * 10)
    cache.put("a", "3", b"x" * 10)
    assert cache.get("a", "1") is None
    assert cache.size_bytes == 20
    cache.put("a", "big", b"x" * 100)
    assert cache.get("a", "big") is None


def test_admission_limits() -> None:
    """Per-agent and total limits refuse with a reason; release frees a slot."""
    adm = AdmissionCounter(per_agent=2, total=3)
    assert adm.try_admit("a") is None
    assert adm.try_admit("a") is None
    assert "agent" in (adm.try_admit("a") or "")
    assert adm.try_admit("b") is None
    assert "in all" in (adm.try_admit("c") or "")
    adm.release("a")
    assert adm.try_admit("c") is None
    assert adm.depths() == {"a": 1, "b": 1, "c": 1}
    with pytest.raises(RuntimeError):
        adm.release("zzz")


def test_bounded_map_forgets_oldest() -> None:
    """A BoundedMap keeps the newest keys."""
    m: BoundedMap[str, int] = BoundedMap(2)
    m.put("a", 1)
    m.put("b", 2)
    m.put("c", 3)
    assert "a" not in m
    assert (m.get("b"), m.get("c"), len(m)) == (2, 3, 2)
