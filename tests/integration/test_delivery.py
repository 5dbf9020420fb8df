"""Delivery guarantees per role, against a real Mosquitto with persistence (docs/RELIABILITY.md).

- A single bridge (role ``all``) subscribes without ``$share``: Mosquitto restores its session's
  subscriptions after a broker restart, so an utterance published before the bridge is back is
  analysed when it returns.
- A shared member (role ``analyze``) is not covered across that gap on Mosquitto (shared
  subscriptions are not restored); the sender's retry with the same id closes it.
- A member killed with SIGKILL stops taking a share as soon as the broker notices (its last
  will); one that gets SIGTERM ends its session even when it asked for a long expiry.
- An utterance delivered twice is analysed once.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from agent_bridge.testing import BridgeProcess, Mosquitto
from tests.integration.test_faults import (
    CLIPS,
    Outputs,
    ahealth,
    assert_no_tracebacks,
    broker_with_persistence,
    publish,
    retained,
    running_bridge,
    wait_health,
)

pytestmark = [pytest.mark.broker]

#: The bridge waits 1.5 to 3 s before its first reconnection, so a test can publish into the
#: gap between the broker's return and the bridge's.
SLOW_RECONNECT = {"EMOMORPH_MQTT_RECONNECT_MIN_S": "3", "EMOMORPH_MQTT_RECONNECT_MAX_S": "3"}


def wav_topic(agent: str, utterance: str) -> str:
    return f"eca/{agent}/utterance/{utterance}/wav"


async def _restart_broker_and_publish_into_gap(
    broker: Mosquitto, bridge: BridgeProcess, agent: str
) -> None:
    """Restart the broker and publish ``gap`` while the bridge is still disconnected."""
    await asyncio.to_thread(broker.stop)
    await wait_health(bridge, lambda b: not b["broker_connected"], 15)
    await asyncio.to_thread(broker.start, broker.port)
    await publish(broker, (wav_topic(agent, "gap"), CLIPS[0].wav))
    # The test means something only if the bridge really was away when "gap" was published.
    assert not (await ahealth(bridge))["broker_connected"]


async def test_single_bridge_gets_what_was_published_before_it_reconnected(unique_id: str) -> None:
    """Role all, broker restarted (persistence on), an utterance published before the bridge has
    reconnected: it is analysed once the bridge is back (plain subscriptions persist)."""
    agent = unique_id
    with broker_with_persistence() as broker:
        async with running_bridge(broker, f"{unique_id}-all", env=SLOW_RECONNECT) as bridge:
            await _restart_broker_and_publish_into_gap(broker, bridge, agent)
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await out.wait_until(lambda: "gap" in out.analysed(), 60)
                assert out.errors() == []
            body = await ahealth(bridge)
            assert body["counts"]["analysed"] == 1
    assert_no_tracebacks(bridge)


async def test_shared_member_misses_the_gap_and_a_retry_closes_it(unique_id: str) -> None:
    """Role analyze on Mosquitto: the utterance published into the restart gap reaches nobody
    (shared subscriptions are not restored), as documented; an utterance after the bridge is back
    is analysed, and the sender's retry of the missed one (same id) is analysed once."""
    agent = unique_id
    with broker_with_persistence() as broker:
        async with running_bridge(
            broker, f"{unique_id}-an", "--role", "analyze", env=SLOW_RECONNECT
        ) as bridge:
            await _restart_broker_and_publish_into_gap(broker, bridge, agent)
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await wait_health(bridge, lambda b: b["broker_connected"], 30)
                await publish(broker, (wav_topic(agent, "later"), CLIPS[1].wav))
                await out.wait_until(lambda: "later" in out.analysed(), 60)
                # "gap" would have been delivered before "later" (one subscription, in order).
                body = await ahealth(bridge)
                assert body["queues"]["analysis_total"] == 0
                assert "gap" not in out.analysed()
                assert body["counts"]["analysed"] == 1
                # The sender retries what got no analysis.
                await publish(broker, (wav_topic(agent, "gap"), CLIPS[0].wav))
                await out.wait_until(lambda: "gap" in out.analysed(), 60)
                assert sorted(out.analysed()) == ["gap", "later"]
    assert_no_tracebacks(bridge)


async def test_kill9_of_one_of_two_analyze_bridges(unique_id: str) -> None:
    """SIGKILL one of two analyze bridges; once the broker has noticed (its last will), 20
    utterances are all analysed by the survivor: the dead member's session (expiry 0) takes no
    share."""
    agent = unique_id
    names = [f"k{i:02d}" for i in range(20)]
    with broker_with_persistence() as broker:
        async with (
            running_bridge(broker, f"{unique_id}-a", "--role", "analyze") as survivor,
            running_bridge(broker, f"{unique_id}-b", "--role", "analyze") as victim,
        ):
            assert victim.process is not None
            victim.process.kill()
            killed_at = time.monotonic()
            await asyncio.to_thread(victim.process.wait)
            status = f"eca/_bridge/{unique_id}-b/status"
            async with asyncio.timeout(10):
                while await retained(broker, status) != b"offline":  # noqa: ASYNC110 - the will
                    await asyncio.sleep(0.05)
            noticed_s = time.monotonic() - killed_at
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await publish(broker, *((wav_topic(agent, n), CLIPS[0].wav) for n in names))
                await out.wait_until(lambda: set(names) <= set(out.analysed()), 120)
                assert out.errors() == []
                assert sorted(out.analysed()) == names
            assert (await ahealth(survivor))["counts"]["analysed"] == len(names)
    # On one host the broker sees the closed socket at once (a lost host: 1.5 x keepalive_s).
    assert noticed_s < 5.0, noticed_s
    assert_no_tracebacks(survivor)


async def test_sigterm_ends_a_shared_session_even_with_a_long_expiry(unique_id: str) -> None:
    """A shared member that connected with a one-hour session expiry gets SIGTERM: it sends
    DISCONNECT with expiry 0, so every utterance published afterwards goes to the other member
    (none waits in the stopped one's session)."""
    agent = unique_id
    names = [f"s{i:02d}" for i in range(10)]
    long_expiry = {"EMOMORPH_MQTT_SHARED_SESSION_EXPIRY_S": "3600"}
    with broker_with_persistence() as broker:
        async with (
            running_bridge(broker, f"{unique_id}-a", "--role", "analyze") as stays,
            running_bridge(broker, f"{unique_id}-b", "--role", "analyze", env=long_expiry) as goes,
        ):
            assert await asyncio.to_thread(goes.stop) == 0
            async with Outputs(broker, f"eca/{agent}/#") as out:
                await publish(broker, *((wav_topic(agent, n), CLIPS[1].wav) for n in names))
                await out.wait_until(lambda: set(names) <= set(out.analysed()), 120)
                assert sorted(out.analysed()) == names
            assert (await ahealth(stays))["counts"]["analysed"] == len(names)
    assert_no_tracebacks(goes)


async def test_duplicate_delivery_gives_one_analysis(unique_id: str) -> None:
    """The same utterance delivered twice (QoS 1 at least once) is analysed and published once;
    the repeat is counted in /healthz as a duplicate."""
    agent = unique_id
    with broker_with_persistence() as broker:
        async with running_bridge(broker, f"{unique_id}-d") as bridge:
            async with Outputs(broker, f"eca/{agent}/#") as out:
                message = (wav_topic(agent, "twice"), CLIPS[2].wav)
                await publish(broker, message)
                await out.wait_until(lambda: "twice" in out.analysed(), 60)
                await publish(broker, message)  # after its analysis
                await wait_health(bridge, lambda b: b["counts"]["duplicates"] == 1, 30)
                await publish(broker, message, (wav_topic(agent, "after"), CLIPS[3].wav))
                await out.wait_until(lambda: "after" in out.analysed(), 60)
                body = await ahealth(bridge)
            assert out.analysed().count("twice") == 1
            assert body["counts"]["duplicates"] == 2
            assert body["counts"]["analysed"] == 2
            emotions = [t for t, _ in out.messages if t.endswith("/emotion")]
            emotionml = [t for t, _ in out.messages if t.endswith("/emotionml")]
            assert len(emotionml) == 2 and len(emotions) >= 2
    assert_no_tracebacks(bridge)
