"""pytest plugin (entry point ``emomorph``): fixtures for testing code that talks to emomorph.

Fixtures:
    mosquitto_broker: a real Mosquitto on a free loopback port, yields the
        :class:`~agent_bridge.testing.Mosquitto` (``.url`` is ``mqtt://127.0.0.1:PORT``).
    module_mosquitto: the same, shared by the tests of one module.
    unique_id: a fresh id for topics, so tests never see each other's messages.
    emomorph_bridge: a real ``emomorph serve`` process against ``mosquitto_broker`` on a free
        HTTP port, yields the :class:`~agent_bridge.testing.BridgeProcess` (``.http_url``,
        ``.broker_url``); stopped with SIGTERM afterwards.

Outside CI, a missing ``mosquitto`` skips the test with the reason; under ``CI=true`` it fails.
"""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import pytest

from agent_bridge.testing import BridgeProcess, ComponentMissingError, Mosquitto, in_ci


def require(reason: str) -> None:
    """Skip (developer machine) or fail (CI) a test whose real component is missing."""
    if in_ci():
        pytest.fail(f"required component missing under CI: {reason}")
    pytest.skip(reason)


def _mosquitto() -> Iterator[Mosquitto]:
    try:
        broker = Mosquitto()
    except ComponentMissingError as exc:
        require(str(exc))
    with broker:
        yield broker


@pytest.fixture
def mosquitto_broker() -> Iterator[Mosquitto]:
    """A real Mosquitto broker for one test, stopped by pid afterwards."""
    yield from _mosquitto()


@pytest.fixture(scope="module")
def module_mosquitto() -> Iterator[Mosquitto]:
    """A real Mosquitto shared by one test module (give each test its own agent id)."""
    yield from _mosquitto()


@pytest.fixture
def unique_id() -> str:
    """A topic-safe id unique to this test."""
    return f"t{uuid.uuid4().hex[:12]}"


@pytest.fixture
def emomorph_bridge(mosquitto_broker: Mosquitto, unique_id: str) -> Iterator[BridgeProcess]:
    """A real bridge process (one analysis worker) for one test.

    Example::

        async def test_my_agent(emomorph_bridge):
            async with BridgeClient(emomorph_bridge.broker_url, "robot") as bridge:
                speech = await bridge.speak(wav_bytes)
    """
    with BridgeProcess(
        mosquitto_broker.url, client_id=f"pytest-{unique_id}", extra_args=("--workers", "1")
    ) as bridge:
        yield bridge
