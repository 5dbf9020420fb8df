"""MQTT frame messages and the output's latest-frame-wins parking (no broker needed)."""

from __future__ import annotations

import aiomqtt
import pytest

from agent_bridge.animation import Channels, load_profile
from agent_bridge.outputs.base import Frame
from agent_bridge.outputs.mqtt_frames import PENDING_PER_AGENT, MqttFramesOutput, MqttFramesSettings
from agent_bridge.web.http import route
from schemas import SchemaError, Topics
from schemas.frames import MqttFrame, MqttRig, rig_id


def test_rig_and_frame_round_trip_and_rig_id() -> None:
    """Both messages decode to what was encoded; the rig id depends on profile and names only."""
    rig = MqttRig.build("robot", "emotion", 30.0, ("happy", "mouthOpen"))
    assert MqttRig.decode(rig.encode()) == rig
    assert rig.rig == rig_id("emotion", ("happy", "mouthOpen"))
    assert rig.rig != rig_id("emotion", ("mouthOpen", "happy"))
    frame = MqttFrame(rig.rig, 7, 1.5, None, (0.25, 1.0))
    assert MqttFrame.decode(frame.encode()) == frame
    assert len(frame.encode()) < 120
    with pytest.raises(SchemaError, match="weights"):
        MqttFrame.decode(
            b'{"type":"mqtt_frame","rig":"x","seq":1,"t":0,"utterance":null,"weights":[2]}'
        )


def test_topics() -> None:
    """Rig and frames topics sit beside the agent's other outputs."""
    assert Topics("eca").rig("robot") == "eca/robot/rig"
    assert Topics("site/eca").frames("robot") == "site/eca/robot/frames"


def _output(agents: tuple[str, ...] = ()) -> MqttFramesOutput:
    rig = load_profile("emotion").rig()
    return MqttFramesOutput(
        MqttFramesSettings(enabled=True, agents=agents),
        rig,
        30.0,
        Topics("eca"),
        lambda: aiomqtt.Client("127.0.0.1", 1),
    )


def test_parks_latest_frame_per_agent_and_counts_drops() -> None:
    """While connected frames wait in order, the oldest pushed out past the bound (counted);
    while disconnected frames are counted as dropped and nothing is parked; the rig is due once
    per agent."""
    out = _output()
    frames = [Frame("a", 1, 1 / 30, Channels(happy=0.5)), Frame("b", 1, 1 / 30, Channels())]
    out.consume(frames)
    assert out.frames_offline == 2  # not connected yet
    assert not out._pending
    out.connected = True
    out.consume(frames)
    for seq in range(2, 2 + PENDING_PER_AGENT):
        out.consume([Frame("a", seq, seq / 30, Channels(happy=0.6))])
    assert out.frames_replaced == 1  # a's frame 1 pushed out by the newer ones
    parked = [MqttFrame.decode(p) for p in out._pending["a"]]
    assert [p.seq for p in parked] == list(range(2, 2 + PENDING_PER_AGENT))
    assert parked[-1].weights[0] == pytest.approx(0.6)
    assert out._rig_due == {"a", "b"}
    assert out.counters()["frames"] == 4 + PENDING_PER_AGENT


def test_agent_selection() -> None:
    """With agents set, other agents' frames are not wanted."""
    out = _output(("a",))
    assert out.wants("a")
    assert not out.wants("b")


def test_viewer_serves_mqtt_browser_build_only() -> None:
    """/node_modules/mqtt/dist/ is routed for the viewer's import map; the rest of the package
    is not."""
    served = route("/node_modules/mqtt/dist/mqtt.esm.js")
    assert (served.kind, served.package, served.rest) == ("three", "mqtt/dist", "mqtt.esm.js")
    assert route("/node_modules/mqtt/package.json").kind == "not_found"
