"""The WebSocket viewers' side of the frame stream: who watches which agent, and what they get.

Pure: no clock, no socket. The server (:mod:`agent_bridge.outputs.websocket`) registers each
connection as a :class:`Sink` - a synchronous write and its unsent byte count - and this output
writes to it, in the way ``websockets.broadcast`` writes (no await per viewer), guarded by each
connection's write buffer:

- frames: latest frame wins. A viewer whose unsent bytes exceed ``buffer_bytes`` skips this frame
  (counted); when it drains, it gets the newest frame, never a backlog. A stalled viewer therefore
  holds at most ``buffer_bytes`` plus one frame, and costs the others nothing;
- sentence messages: a per-viewer queue of ``sentence_queue`` messages, sent as soon as the
  buffer allows; when full, the oldest is dropped (counted);
- rig messages are written at once (they change the meaning of the frames that follow).

Each frame is encoded once per distinct rig and pose choice, and that text goes to every viewer
with that rig.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

from agent_bridge.outputs.base import Frame, RigLike
from schemas import FrameMessage, RigMessage, SentenceAnalysis, SentenceMessage

if TYPE_CHECKING:
    from agent_bridge.outputs import OutputContext


class Sink(Protocol):
    """A viewer connection: a sync write and its unsent byte count."""

    def write_text(self, text: bytes) -> None:
        """Send ``text`` (UTF-8 JSON) as one WebSocket text message, without waiting."""

    def buffered(self) -> int: ...


@dataclass(eq=False)
class Viewer:
    """One WebSocket viewer of one agent."""

    sink: Sink
    agent: str
    profile: str
    rig: RigLike
    sentences: deque[bytes]
    #: Whether frames carry the pose (``pose=0`` on ``/ws`` asks for version-1 frames only).
    pose: bool = True
    frames_sent: int = 0
    frames_skipped: int = 0
    sentences_dropped: int = 0


VIEWER_COUNTERS = ("frames_sent", "frames_skipped", "sentences_dropped")


def _viewer_counts(viewer: Viewer) -> dict[str, int]:
    return {name: getattr(viewer, name) for name in VIEWER_COUNTERS}


class ViewerFanout:
    """The WebSocket output: viewers by agent, frames and sentences to each.

    Args:
        fps: frame rate, announced in rig messages.
        buffer_bytes: per-viewer unsent bytes above which frames are skipped.
        sentence_queue: sentence messages kept per viewer.
    """

    name = "websocket"

    def __init__(self, *, fps: float, buffer_bytes: int, sentence_queue: int) -> None:
        self.fps = fps
        self.buffer_bytes = buffer_bytes
        self.sentence_queue = sentence_queue
        self.viewers: dict[str, set[Viewer]] = {}
        #: Frames encoded (once per distinct rig per tick), since start.
        self.frames_built = 0
        # Counters of viewers that have left, so totals since start survive disconnects.
        self._departed: Counter[str] = Counter()

    # the output seam ------------------------------------------------------------------------
    def wants(self, agent: str) -> bool:
        return bool(self.viewers.get(agent))

    def watchers(self, agent: str) -> int:
        return len(self.viewers.get(agent, ()))

    def consume(self, frames: Sequence[Frame]) -> None:
        """Write each frame to the agent's viewers that are not behind."""
        for frame in frames:
            texts: dict[tuple[int, bool], bytes] = {}
            for viewer in self.viewers.get(frame.agent, ()):
                if viewer.sentences:
                    self._flush_sentences(viewer)
                if viewer.sink.buffered() > self.buffer_bytes:
                    viewer.frames_skipped += 1
                    continue
                key = (id(viewer.rig), viewer.pose)
                text = texts.get(key)
                if text is None:
                    pose = frame.pose if viewer.pose else None
                    message = FrameMessage(
                        frame.seq, frame.t, frame.utterance, frame.weights(viewer.rig), pose
                    )
                    text = message.encode()
                    texts[key] = text
                    self.frames_built += 1
                viewer.sink.write_text(text)
                viewer.frames_sent += 1

    def sentences(self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis]) -> None:
        """Queue sentence messages for the agent's viewers and send what their buffers allow."""
        viewers = self.viewers.get(agent)
        if not viewers or not sentences:
            return
        texts = [
            SentenceMessage(
                agent, utterance, s.index, s.start, s.end, s.magnitudes, confidence=s.confidence
            ).encode()
            for s in sentences
        ]
        for viewer in viewers:
            for text in texts:
                if len(viewer.sentences) == viewer.sentences.maxlen:
                    viewer.sentences_dropped += 1
                viewer.sentences.append(text)
            self._flush_sentences(viewer)

    def counters(self) -> dict[str, int]:
        """Frames sent and skipped and sentences dropped, over every viewer since start
        (connected or gone), and the viewers connected now."""
        totals = Counter(self._departed)
        for viewers in self.viewers.values():
            for viewer in viewers:
                totals.update(_viewer_counts(viewer))
        return {**{name: totals[name] for name in VIEWER_COUNTERS}, "viewers": self.count()}

    async def start(self) -> None:
        """Nothing to open: the server owns the sockets."""

    async def close(self) -> None:
        """Nothing to close: the server closes its connections."""

    # viewers --------------------------------------------------------------------------------
    def count(self) -> int:
        """Viewers connected now."""
        return sum(len(v) for v in self.viewers.values())

    def add(
        self, sink: Sink, agent: str, profile: str, rig: RigLike, *, pose: bool = True
    ) -> Viewer:
        """Register a viewer and write its rig message."""
        viewer = Viewer(sink, agent, profile, rig, deque(maxlen=self.sentence_queue), pose)
        self.viewers.setdefault(agent, set()).add(viewer)
        self.set_rig(viewer, rig)
        return viewer

    def remove(self, viewer: Viewer) -> None:
        """Forget a viewer that left (its counts stay in the totals); idempotent."""
        viewers = self.viewers.get(viewer.agent)
        if viewers is not None and viewer in viewers:
            viewers.discard(viewer)
            if not viewers:
                del self.viewers[viewer.agent]
            self._departed.update(_viewer_counts(viewer))

    def set_rig(
        self,
        viewer: Viewer,
        rig: RigLike,
        unmatched: Iterable[str] = (),
        missing: Iterable[str] = (),
    ) -> None:
        """Switch a viewer to ``rig`` and write the rig message before any further frame."""
        viewer.rig = rig
        message = RigMessage(
            viewer.agent,
            viewer.profile,
            self.fps,
            tuple(rig.targets),
            tuple(unmatched),
            tuple(missing),
        )
        viewer.sink.write_text(message.encode())

    def _flush_sentences(self, viewer: Viewer) -> None:
        while viewer.sentences and viewer.sink.buffered() <= self.buffer_bytes:
            viewer.sink.write_text(viewer.sentences.popleft())


def build(context: OutputContext) -> ViewerFanout:
    """The WebSocket output (always on where the bridge serves viewers)."""
    cfg = context.config
    return ViewerFanout(
        fps=cfg.animation.fps,
        buffer_bytes=cfg.outputs.websocket.buffer_bytes,
        sentence_queue=cfg.outputs.websocket.sentence_queue,
    )
