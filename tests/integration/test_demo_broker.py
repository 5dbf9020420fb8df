"""The demo's private Mosquitto: it skips a port another broker holds, and a missing mosquitto is
one clear line, not a traceback."""

from __future__ import annotations

import pytest

from agent_bridge.commands.demo import reporting_broker_missing
from agent_bridge.shell.mosquitto import INSTALL_HINT, ComponentMissingError, Mosquitto, spare_port

pytestmark = [pytest.mark.broker]


def test_a_port_held_by_another_broker_is_skipped(mosquitto_broker: Mosquitto) -> None:
    """With the first port taken by a running broker, the demo broker starts on the next one
    (and is not fooled into thinking the other broker is its own)."""
    spare = spare_port()
    while spare == mosquitto_broker.port:
        spare = spare_port()
    demo = Mosquitto()
    try:
        demo.start_first_free([mosquitto_broker.port, spare])
        assert demo.port == spare
        assert demo.process is not None
        assert demo.process.poll() is None
    finally:
        demo.close()
    other = Mosquitto()
    try:
        with pytest.raises(OSError, match="no free port"):
            other.start_first_free([mosquitto_broker.port])
    finally:
        other.close()


def test_missing_mosquitto_says_how_to_get_it(capsys: pytest.CaptureFixture[str]) -> None:
    """``emomorph demo`` without mosquitto: exit status 1 and one line naming the install
    commands and the way to go without it."""

    def main() -> int:
        raise ComponentMissingError(f"mosquitto is not installed ({INSTALL_HINT})")

    assert reporting_broker_missing(main) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "apt-get install mosquitto" in err
    assert "emomorph serve --broker" in err
