"""The hub, the frame fan-out and the WebSocket output: latest frame wins for a slow viewer,
sentences bounded, rigs first, agents bounded.

The engine and rig here are small stand-ins for the pure animation engine, so the hub's and the
outputs' own rules (who gets which frame, what is dropped) can be checked without the engine's
numbers.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import Hub
from agent_bridge.outputs.viewers import ViewerFanout
from schemas import Analysis, Magnitudes, SentenceAnalysis


@dataclass
class _Channels:
    utterance: str | None
    level: float
    pose: None = None


class _Engine:
    def __init__(self) -> None:
        self.starts: dict[str, float] = {}

    def feed(self, analysis: Analysis, start: float) -> None:
        self.starts[analysis.utterance] = start

    def set_start(self, utterance_id: str, start: float) -> None:
        self.starts[utterance_id] = start

    def channels_at(self, t: float) -> _Channels:
        for uid, start in self.starts.items():
            if start <= t:
                return _Channels(uid, min(1.0, t - start))
        return _Channels(None, 0.0)

    def prune(self, t: float) -> None:
        return None


class _Rig:
    targets = ("a", "b")

    def weights(self, channels: Any) -> tuple[float, float]:
        return (channels.level, 0.0)


class _Sink:
    def __init__(self, backlog: int = 0) -> None:
        self.backlog = backlog
        self.texts: list[bytes] = []

    def write_text(self, text: bytes) -> None:
        self.texts.append(text)

    def buffered(self) -> int:
        return self.backlog

    def types(self) -> list[str]:
        return [json.loads(t)["type"] for t in self.texts]


def _analysis(utt: str, n: int = 1) -> Analysis:
    sents = tuple(SentenceAnalysis(i, float(i), i + 1.0, Magnitudes(happy=0.5)) for i in range(n))
    return Analysis("r", utt, float(n), sents, 100.0, (-30.0,) * (100 * n), "m")


@dataclass
class _Bridge:
    """The hub with the WebSocket output on the frame stream, wired as the bridge wires them."""

    hub: Hub
    viewers: ViewerFanout
    frames: FrameFanout

    def add_viewer(self, sink: _Sink, agent: str, now: float = 0.0) -> Any:
        self.hub.agent(agent, now)
        return self.viewers.add(sink, agent, "emotion", _Rig())

    def tick(self, seq: int, t: float) -> int:
        return self.frames.tick(seq, t)


def _hub(queue: int = 4, max_agents: int = 1000) -> _Bridge:
    hub = Hub(lambda agent: _Engine(), max_agents=max_agents)
    viewers = ViewerFanout(fps=30.0, buffer_bytes=1000, sentence_queue=queue)
    frames = FrameFanout(hub, [viewers])
    hub.watched, hub.on_sentences = frames.watched, frames.sentences
    return _Bridge(hub, viewers, frames)


def test_rig_then_frames_then_sentences() -> None:
    """A viewer gets its rig first, then a frame per tick, and sentences as they arrive."""
    b = _hub()
    hub = b.hub
    sink = _Sink()
    b.add_viewer(sink, "r")
    b.tick(1, 100.0)
    hub.feed(_analysis("u1", 2), 100.0, 100.0)
    b.tick(2, 100.5)
    assert sink.types() == ["rig", "frame", "sentence", "sentence", "frame"]
    last = json.loads(sink.texts[-1])
    assert (last["seq"], last["utterance"], last["weights"]) == (2, "u1", [0.5, 0.0])


def test_slow_viewer_skips_frames_and_costs_others_nothing() -> None:
    """A viewer over its buffer bound skips frames; the healthy one gets every frame."""
    b = _hub()
    slow, fast = _Sink(backlog=10_000), _Sink()
    v_slow = b.add_viewer(slow, "r")
    b.add_viewer(fast, "r")
    for seq in range(10):
        b.tick(seq, seq / 30)
    assert fast.types().count("frame") == 10
    assert slow.types() == ["rig"]
    assert v_slow.frames_skipped == 10
    slow.backlog = 0
    b.tick(10, 10 / 30)
    assert json.loads(slow.texts[-1])["seq"] == 10  # the newest frame, not a backlog


def test_viewer_totals_keep_the_counts_of_viewers_that_left() -> None:
    """Health totals are since start: a stalled viewer's skips still count after it is closed."""
    b = _hub()
    slow, fast = _Sink(backlog=10_000), _Sink()
    v_slow = b.add_viewer(slow, "r")
    v_fast = b.add_viewer(fast, "r")
    for seq in range(5):
        b.tick(seq, seq / 30)
    b.viewers.remove(v_slow)
    b.viewers.remove(v_slow)  # a second close of the same viewer counts once
    b.tick(5, 5 / 30)
    totals = b.viewers.counters()
    assert totals == {"frames_sent": 6, "frames_skipped": 5, "sentences_dropped": 0, "viewers": 1}
    b.viewers.remove(v_fast)
    assert b.viewers.counters()["frames_sent"] == 6


def test_sentence_queue_drops_oldest() -> None:
    """A stalled viewer keeps only the newest sentence messages."""
    b = _hub(queue=2)
    hub = b.hub
    sink = _Sink(backlog=10_000)
    viewer = b.add_viewer(sink, "r")
    hub.feed(_analysis("u1", 3), 0.0, 0.0)
    assert viewer.sentences_dropped == 1
    sink.backlog = 0
    b.tick(1, 1.0)
    sentences = [json.loads(t) for t in sink.texts if json.loads(t)["type"] == "sentence"]
    assert [s["sentence"] for s in sentences] == [1, 2]


def test_playback_before_analysis_sets_the_start() -> None:
    """A playback event that arrives before the analysis decides its start time."""
    b = _hub()
    hub = b.hub
    hub.playback("r", "u1", 500.0, 0.0)
    start = hub.feed(_analysis("u1"), 400.0, 0.0)
    assert start == 500.0
    hub.playback("r", "u1", 600.0, 0.0)
    engine = hub.agents["r"].engine
    assert isinstance(engine, _Engine)
    assert engine.starts["u1"] == 600.0


def test_weights_computed_once_per_rig() -> None:
    """Viewers sharing a rig share one encoded frame per tick."""
    b = _hub()
    hub = b.hub
    rig = _Rig()
    sinks = [_Sink() for _ in range(50)]
    hub.agent("r", 0.0)
    for s in sinks:
        b.viewers.add(s, "r", "emotion", rig)
    b.tick(1, 1.0)
    assert b.viewers.frames_built == 1 and b.frames.frames_built == 1
    assert len({s.texts[-1] for s in sinks}) == 1


def test_idle_agents_are_forgotten() -> None:
    """An agent without viewers and activity is dropped after the idle time."""
    b = _hub()
    hub = b.hub
    hub.feed(_analysis("u1"), 0.0, now=0.0)
    assert hub.forget_idle(10.0, 60.0) == []
    assert hub.forget_idle(100.0, 60.0) == ["r"]


def test_agent_count_is_bounded() -> None:
    """Past max_agents the least recently active agent without viewers is forgotten."""
    b = _hub(max_agents=3)
    hub = b.hub
    b.add_viewer(_Sink(), "watched")
    for i, name in enumerate(["a", "b", "c", "d"]):
        hub.agent(name, now=float(i + 1))
    assert set(hub.agents) == {"watched", "c", "d"}
    assert hub.agents_evicted == 2


def test_stream_begin_extend_finish_through_the_hub() -> None:
    """A playback event that came first sets a stream's start; sentences are extended with the
    numbers the analysis message carries, so finishing with the decoded analysis keeps every
    answer already given."""
    from agent_bridge.animation import Engine

    hub = Hub(lambda agent: Engine())
    hub.playback("a", "s", 100.0, now=99.0)
    assert hub.begin("a", "s", 100.5, now=99.5) == 100.0
    raw = SentenceAnalysis(0, 0.123456789, 0.987654321, Magnitudes(0.712345678, 0, 0, 0, 0))
    assert hub.extend("a", "s", 101.0, sentences=[raw], envelope_db=[-30.0] * 120)
    engine = hub.agent("a").engine
    assert isinstance(engine, Engine)
    shown = [engine.channels_at(100.0 + k / 30) for k in range(60)]
    final = Analysis(
        agent="a",
        utterance="s",
        duration=1.2,
        sentences=(raw,),
        envelope_rate=100.0,
        envelope_db=(-30.0,) * 120,
        model="m",
        started_at=100.0,
    )
    assert hub.finish(Analysis.decode(final.encode()), 102.0)
    assert [engine.channels_at(100.0 + k / 30) for k in range(60)] == shown
    assert shown[-1].happy > 0.5
    assert not hub.finish(Analysis.decode(final.encode()), 102.5)  # finished already: feed it


def test_pose_goes_to_viewers_that_accept_it() -> None:
    """A posed frame reaches a default viewer as version 2 and a ``pose=0`` viewer as version 1,
    each encoded once."""
    from agent_bridge.animation import Channels
    from agent_bridge.outputs.base import Frame
    from schemas.channels import Pose

    viewers = ViewerFanout(fps=30.0, buffer_bytes=1000, sentence_queue=4)
    modern, legacy = _Sink(), _Sink()
    rig = _PoseRig()
    viewers.add(modern, "r", "emotion", rig)
    viewers.add(legacy, "r", "emotion", rig, pose=False)
    face = Channels(happy=0.5, pose=Pose(head=(0.0, 0.0, 0.0, 1.0)))
    viewers.consume([Frame("r", 7, 7 / 30, face)])
    new, old = json.loads(modern.texts[-1]), json.loads(legacy.texts[-1])
    assert (new["version"], new["pose"]) == (2, {"head": [0.0, 0.0, 0.0, 1.0]})
    assert old["version"] == 1 and "pose" not in old
    assert new["weights"] == old["weights"] == [0.5]
    assert viewers.frames_built == 2


class _PoseRig:
    targets = ("happy",)

    def weights(self, channels: Any) -> tuple[float]:
        return (channels.happy,)
