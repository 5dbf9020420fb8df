"""The bridge process: a thin asyncio shell around the pure parts.

One :class:`asyncio.TaskGroup` owns the named tasks::

    mqtt      the broker link (:class:`~agent_bridge.shell.mqtt_link.MqttLink`): connect,
              subscribe, read inputs, write the outbox, say goodbye
    ticker    one frame for every watched agent every 1/fps s, on the epoch clock
    janitor   once a second: idle streams time out, engines prune, idle agents are forgotten
    analyze … one task per admitted utterance, awaiting the process pool
    look …    one task per look at a stream, as the stream core asks for it

Beside them one helper thread runs the streams' viseme steps (numpy, off the event loop; at most
one step per stream at a time, so the thread's queue holds at most one per open stream).

Pure parts it drives: :class:`~agent_bridge.inputs.mqtt.InputRouter` (topics and payloads to
actions), :class:`~agent_bridge.core.stream.StreamCore` (what a streamed utterance does when; the
shell performs its actions), :class:`~agent_bridge.core.hub.Hub` (engines and viewers), the
predictor (in workers, through :class:`~agent_bridge.analysis.executor.AnalysisExecutor`) and
the animation engine.

Time: frames are computed at ``t = seq / fps`` seconds since the epoch, and every analysis carries
``started_at`` (the playback event's time, else the moment the analysis was ready, or for a
stream the moment its first chunk arrived; both plus ``start_delay_s``), so every
bridge that animates an agent computes the same frame for the same ``seq``.

Outbound MQTT messages go through the link's bounded outbox
(:data:`~agent_bridge.shell.mqtt_link.OUTBOX_LIMIT` messages; when full the oldest is dropped and
counted), so a broker outage never blocks analysis or frames.

Delivery (docs/RELIABILITY.md): a whole-utterance WAV is acknowledged to the broker (QoS 1
PUBACK) only once its outcome, analysis or error event, has been written to the connection,
so an utterance held by a bridge that dies is delivered again (to its persistent session, or
by brokers that do so to another member of a shared group); every other message is
acknowledged as it is read. Repeats are recognised by utterance id
(:class:`~agent_bridge.inputs.mqtt.RecentUtterances`). On SIGTERM a bridge with a persistent
session hands back the WAVs it holds (unacknowledged, so the broker keeps them); a member of a
shared group unsubscribes, finishes what it holds for up to ``shutdown_drain_s`` and ends its
session (DISCONNECT with session expiry 0).
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import functools
import logging
import time
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from agent_bridge import __version__
from agent_bridge.analysis.backend import (
    PredictorFactory,
    ShippedPredictor,
    shipped_viseme_stream,
)
from agent_bridge.analysis.executor import AnalysisExecutor, Job
from agent_bridge.animation import Engine, EngineConfig, agent_seed
from agent_bridge.config import BridgeConfig
from agent_bridge.core.buffers import AudioCache, BoundedMap
from agent_bridge.core.frames import FrameFanout
from agent_bridge.core.hub import EngineLike, Hub
from agent_bridge.core.rigs import RigProvider
from agent_bridge.core.stream import (
    AbandonFace,
    Announce,
    BeginFace,
    CancelLook,
    Closed,
    ExtendFace,
    Finish,
    KeepAudio,
    Reject,
    RunEnvelope,
    RunLook,
    RunVisemes,
    StreamAction,
    StreamCore,
    VisemeFactory,
    envelope_levels,
    viseme_frames,
)
from agent_bridge.errors import InputRejected
from agent_bridge.inputs.mqtt import (
    AnalysisArrived,
    AnalyzeSamples,
    AnalyzeWav,
    Duplicate,
    InputRouter,
    PlaybackAt,
    RecentUtterances,
    StreamGrew,
    UtteranceKey,
)
from agent_bridge.inputs.streams import StreamAssembler
from agent_bridge.outputs import OUTPUTS, OutputBuilder, OutputContext
from agent_bridge.outputs.base import Output
from agent_bridge.outputs.render import MjpegStreams
from agent_bridge.outputs.viewers import VIEWER_COUNTERS, ViewerFanout
from agent_bridge.outputs.websocket import ViewerServer
from agent_bridge.shell.mqtt_link import Ack, MqttLink
from agent_bridge.shell.ticker import Ticker, TickTimes
from schemas import (
    Analysis,
    EmotionMLDocument,
    SentenceAnalysis,
    SentenceEmotion,
    Topics,
)

log = logging.getLogger("emomorph.bridge")

#: Frame intervals remembered for the health report (about 30 s at 30 fps).
INTERVALS_KEPT = 1000


def default_engine(agent: str, settings: Mapping[str, object] | None = None) -> EngineLike:
    """An engine with the default tuning and layers, seeded by the agent's id.

    ``settings``: the layers' settings by layer name (``BridgeConfig.layers.for_agent``);
    ``None``: their defaults. ``EngineConfig.fps`` is the paper's reference rate for the
    oscillator step (30 fps), not the tick rate: the engine is sampled at any rate, so the
    bridge's fps is not passed here.
    """
    return Engine(EngineConfig(), settings=settings, seed=agent_seed(agent))


class Bridge:
    """The emomorph service.

    Args:
        config: all settings.
        predictor: builds the predictor (:class:`~agent_bridge.analysis.backend.Predictor`).
        engine_factory: makes each agent's animation engine (default: :func:`default_engine`
            with the agent's ``[animation.NAME]`` layer settings, ``config.layers``).
        outputs: the output builders (default: every registered one,
            :data:`agent_bridge.outputs.OUTPUTS`).
        visemes: makes a stream's viseme state, so a streamed utterance's lips move as its
            audio arrives (default: the shipped viseme model); ``None``: a stream's lips come
            with its final analysis only.

    Call :meth:`run` (it returns after :meth:`stop`); :attr:`ready` is set once the HTTP port is
    bound and the first MQTT connection is subscribed.
    """

    def __init__(
        self,
        config: BridgeConfig,
        *,
        predictor: PredictorFactory = ShippedPredictor,
        engine_factory: Callable[[str], EngineLike] | None = None,
        outputs: Sequence[OutputBuilder] = OUTPUTS,
        visemes: VisemeFactory | None = shipped_viseme_stream,
    ) -> None:
        self.config = config
        self.topics = Topics(config.mqtt.prefix)
        self.assembler = StreamAssembler(
            max_bytes=config.inputs.max_wav_bytes,
            max_per_agent=config.inputs.max_streams_per_agent,
            max_total=config.inputs.max_streams_total,
        )
        self.router = InputRouter(
            self.topics,
            self.assembler,
            max_wav_bytes=config.inputs.max_wav_bytes,
            recent=RecentUtterances(
                window_s=config.inputs.duplicate_window_s, limit=config.inputs.duplicate_ids
            ),
        )
        self.analyzes = config.bridge.role in ("all", "analyze")
        self.animates = config.bridge.role in ("all", "animate")
        self.executor = (
            AnalysisExecutor(
                workers=config.analysis.worker_count,
                max_per_agent=config.analysis.max_queue_per_agent,
                max_total=config.analysis.max_queue_total,
                timeout_s=config.analysis.timeout_s,
                max_wait_s=config.analysis.max_wait_s,
                adapt=config.analysis.adapt,
                predictor=predictor,
            )
            if self.analyzes
            else None
        )
        self.rigs = RigProvider()
        context = OutputContext(config, self.rigs)
        built = (make(context) for make in outputs) if self.animates else ()
        self.outputs: list[Output] = [o for o in built if o is not None]
        if engine_factory is None:
            layers = config.layers

            def engine_factory(agent: str) -> EngineLike:
                return default_engine(agent, layers.for_agent(agent))

        self.hub = Hub(engine_factory, max_agents=config.animation.max_agents)
        self.frames = FrameFanout(self.hub, self.outputs)
        self.hub.watched = self.frames.watched
        self.hub.on_sentences = self.frames.sentences
        self.audio = AudioCache(
            per_agent=config.http.audio_cache_utterances, max_bytes=config.http.audio_cache_bytes
        )
        self.server: ViewerServer | None = None
        self.status_topic = self.topics.status(config.mqtt.client_id)
        self._stop = asyncio.Event()
        self.link = MqttLink(
            config,
            status_topic=self.status_topic,
            filters=self._filters(),
            on_message=self._on_message,
            stop=self._stop,
            held_work=self._held_work,
            abandon=self._abandon,
            step=self._stop_step,
        )
        self.ready = self.link.ready
        self._held: dict[UtteranceKey, Ack] = {}  # PUBACKs owed once the outcome is out
        self._jobs: dict[asyncio.Task[None], Job] = {}
        self.streams = (
            StreamCore(
                self.assembler,
                self.executor,
                animates=self.animates,
                start_delay_s=config.animation.start_delay_s,
                visemes=visemes,
            )
            if self.executor is not None
            else None
        )
        self._viseme_factory = visemes if self.animates else None
        self._viseme_pool: ThreadPoolExecutor | None = None
        self._looks: dict[int, _Look] = {}
        self._tg: asyncio.TaskGroup | None = None
        self._own: BoundedMap[tuple[str, str, float], None] = BoundedMap(4096)
        self._playback: BoundedMap[tuple[str, str], float] = BoundedMap(4096)
        self.intervals_ms: deque[float] = deque(maxlen=INTERVALS_KEPT)
        self.ticker: Ticker | None = None
        self.counts = {
            "analysed": 0,
            "rejected": 0,
            "duplicates": 0,
            "analyses_in": 0,
            "playbacks": 0,
        }
        self.started = time.time()
        # Shutdown steps and when each ended, seconds after stop() (in the "stopped" log line).
        self._stop_at: float | None = None
        self._stop_steps: list[tuple[str, float]] = []

    # wiring -------------------------------------------------------------------------------------
    @staticmethod
    def _default_face() -> bytes:
        from morph_gpu import default_face_glb  # only when a viewer asks: GL libraries are heavy

        return default_face_glb()

    @property
    def http_port(self) -> int:
        if self.server is None:
            raise RuntimeError("bridge not started")
        return self.server.port

    @property
    def stopping(self) -> asyncio.Event:
        """Set once :meth:`stop` was called."""
        return self._stop

    def stop(self) -> None:
        """Ask :meth:`run` to shut down gracefully (safe from a signal handler)."""
        if self._stop_at is None:
            self._stop_at = time.monotonic()
        self._stop.set()

    def _stop_step(self, name: str) -> None:
        if self._stop_at is not None:
            self._stop_steps.append((name, time.monotonic() - self._stop_at))

    # run ----------------------------------------------------------------------------------------
    async def run(self) -> None:
        """Serve until :meth:`stop`; then stop input, report abandoned utterances with
        ``shutdown`` events, publish ``offline``, close viewers with 1001 and return."""
        if self.executor is not None:
            await self.executor.start()
        if self.streams is not None and self._viseme_factory is not None:
            # Read the viseme model now, not on the event loop at the first stream.
            await asyncio.to_thread(self._viseme_factory, 16_000)
            self._viseme_pool = ThreadPoolExecutor(1, thread_name_prefix="emomorph-visemes")
        started: list[Output] = []
        try:
            for output in self.outputs:
                await output.start()
                started.append(output)
            # Role analyze registers no viewer output (it serves no viewers).
            viewers = next((o for o in self.outputs if isinstance(o, ViewerFanout)), None)
            mjpeg = next((o for o in self.outputs if isinstance(o, MjpegStreams)), None)
        except BaseException:
            await self._close_outputs(started)
            if self.executor is not None:
                self.executor.close()
            raise
        self.server = ViewerServer(
            self.config,
            self.hub,
            viewers
            if viewers is not None
            else ViewerFanout(fps=1.0, buffer_bytes=0, sentence_queue=1),
            self.rigs,
            self.audio,
            health=self.health,
            face=self._default_face,
            mjpeg=mjpeg,
            serve_viewers=self.animates,
        )
        try:
            await self.server.start()
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                mqtt_task = tg.create_task(self.link.run(), name="mqtt")
                if self.animates:
                    tg.create_task(self._ticker(), name="ticker")
                tg.create_task(self._janitor(), name="janitor")
                await self._stop.wait()
                await mqtt_task
                self._stop_step("mqtt")
                await self.server.close(1001, "bridge shutting down")
                self._stop_step("viewers")
        finally:
            self._stop_step("tasks")
            if self._viseme_pool is not None:
                self._viseme_pool.shutdown(wait=False, cancel_futures=True)
            if self.executor is not None:
                self.executor.close()
                self._stop_step("workers")
            await self._close_outputs(started)
            if self.server is not None:
                await self.server.close(1001, "bridge shutting down")
            self._stop_step("outputs")
            steps = ", ".join(f"{name} {at:.2f}" for name, at in self._stop_steps)
            log.info("bridge stopped (seconds after the stop signal: %s)", steps or "none")

    @staticmethod
    async def _close_outputs(outputs: Sequence[Output]) -> None:
        for output in outputs:
            try:
                await output.close()
            except Exception:
                log.exception("closing output %s failed", output.name)

    # MQTT ---------------------------------------------------------------------------------------
    def _filters(self) -> list[str]:
        filters = [self.topics.playback_filter()]
        if self.analyzes:
            filters += self.topics.audio_filters(shared=self.config.use_shared_subscription)
        if self.animates:
            filters.append(self.topics.analysis_filter())
        return filters

    def _held_work(self) -> set[asyncio.Task[None]]:
        """What a leaving shared member finishes first: its analyses and looks."""
        return set(self._jobs) | {look.task for look in self._looks.values()}

    def _abandon(self) -> None:
        """On stop: report what will not be finished (ahead of ``offline`` in the outbox)."""
        self._abandon_jobs()
        for key in self.assembler.abandon_all():
            self._reject(
                InputRejected(
                    "shutdown", key[0], key[1], "the bridge stopped before this stream ended"
                )
            )

    @property
    def connected(self) -> bool:
        """Whether the MQTT link is connected now."""
        return self.link.connected

    def _publish(self, topic: str, payload: bytes, *, retain: bool = False) -> None:
        self.link.publish(topic, payload, retain=retain)

    def _settle(self, agent: str | None, utterance: str | None, *, analysed: bool) -> None:
        """An utterance's outcome is in the outbox: owe its PUBACK after it, and remember the
        id (analysed) or forget it (rejected: a retry is taken)."""
        if agent is None or utterance is None:
            return
        key = (agent, utterance)
        if analysed:
            self.router.recent.done(key, asyncio.get_running_loop().time())
        else:
            self.router.recent.release(key)
        ack = self._held.pop(key, None)
        if ack is not None:
            self.link.enqueue(ack)

    def _reject(self, exc: InputRejected) -> None:
        self.counts["rejected"] += 1
        event = exc.event()
        topic = self.topics.error_for(exc.agent, self.config.mqtt.client_id)
        log.warning(
            "rejected %s/%s: %s %s",
            (exc.agent or "?")[:80],
            (exc.utterance or "?")[:80],
            exc.code,
            exc.reason,
            extra={
                "fields": {
                    "event": "rejected",
                    "agent": event.agent,
                    "utterance": event.utterance,
                    "code": exc.code,
                }
            },
        )
        self._publish(topic, event.encode())
        self._settle(exc.agent, exc.utterance, analysed=False)

    # inputs -------------------------------------------------------------------------------------
    def _on_message(self, topic: str, payload: bytes, ack: Ack | None = None) -> None:
        """Handle one message; ``ack`` is the PUBACK it is owed (QoS 1), sent once handled
        (a WAV: once its outcome is out)."""
        loop_now = asyncio.get_running_loop().time()
        try:
            action = self.router.route(topic, payload, loop_now)
        except InputRejected as exc:
            self._reject(exc)
            self._stream_failed(exc.agent, exc.utterance)
            action = None
        if ack is not None:
            if isinstance(action, AnalyzeWav):
                self._held[(action.agent, action.utterance)] = ack
            elif isinstance(action, Duplicate) and self.router.recent.in_flight(
                (action.agent, action.utterance)
            ):
                # Sent again (a reconnect) while we still work on it: the PUBACK owed is now
                # this delivery's; the old one belonged to a connection that is gone.
                self._held[(action.agent, action.utterance)] = ack
            else:
                self.link.enqueue(ack)
        if action is None:
            return
        if isinstance(action, Duplicate):
            self.counts["duplicates"] += 1
            log.info(
                "utterance %s/%s arrived again; not analysed twice",
                action.agent[:80],
                action.utterance[:80],
            )
        elif isinstance(action, StreamGrew):
            self._stream_grew(action.agent, action.utterance)
        elif isinstance(action, AnalyzeSamples):
            self._stream_ended(action)
        elif isinstance(action, AnalyzeWav):
            self._submit(action)
        elif isinstance(action, PlaybackAt):
            self.counts["playbacks"] += 1
            self._playback.put((action.agent, action.utterance), action.started_at)
            if self.animates:
                self.hub.playback(action.agent, action.utterance, action.started_at, time.time())
        elif isinstance(action, AnalysisArrived):
            self._analysis_in(action.analysis)

    def _submit(self, job: Job) -> None:
        if self.executor is None or self._tg is None:
            return
        try:
            self.executor.admit(job)
        except InputRejected as exc:
            self._reject(exc)
            return
        self.audio.put(job.agent, job.utterance, job.wav)
        task = self._tg.create_task(
            self._analyze(job), name=f"analyze {job.agent}/{job.utterance}"[:200]
        )
        self._jobs[task] = job
        task.add_done_callback(lambda t: self._jobs.pop(t, None))

    def _abandon_jobs(self) -> None:
        # Streams still open are reported by the assembler (``abandon_all``); ended streams by
        # the stream core; whole WAVs in ``_jobs`` here.
        if self.streams is not None:
            self._perform(self.streams.shutdown())
        hand_back = not self.config.use_shared_subscription
        for task, job in list(self._jobs.items()):
            key = (job.agent, job.utterance)
            if hand_back and key in self._held and task.cancel():
                # Unacknowledged in a persistent session: the broker delivers it again when
                # this bridge returns, so it is analysed then, not reported lost now.
                del self._held[key]
                self.router.recent.release(key)
                continue
            if task.cancel():
                self._reject(
                    InputRejected(
                        "shutdown",
                        job.agent,
                        job.utterance,
                        "the bridge stopped before this utterance was analysed",
                    )
                )
        self._jobs.clear()

    async def _analyze(self, job: Job) -> None:
        if self.executor is None:
            return
        try:
            outcome = await self.executor.analyze(job)
        except InputRejected as exc:
            self._reject(exc)
            return
        except Exception as exc:  # a bug: keep running, tell the sender
            log.exception("analysis of %s/%s failed", job.agent, job.utterance)
            self._reject(
                InputRejected(
                    "internal",
                    job.agent,
                    job.utterance,
                    f"internal error ({type(exc).__name__}); see bridge log",
                )
            )
            return
        self._analysed(job, outcome.analysis, outcome.analysis_ms, announced=0)

    def _analysed(
        self,
        job: Job,
        result: Analysis,
        analysis_ms: float,
        *,
        announced: int,
        begun: float | None = None,
    ) -> None:
        """Publish and animate a finished analysis whose first ``announced`` sentences were
        published already (a stream's, as they closed). A stream whose face was begun at
        ``begun`` is finished in the engine rather than fed."""
        now = time.time()
        start = self._playback.pop((job.agent, job.utterance))
        if start is None:
            start = begun if begun is not None else now + self.config.animation.start_delay_s
        # Animate exactly what is published (its numbers rounded by the codec), so this bridge
        # and every bridge animating from the analysis message compute identical frames.
        payload = dataclasses.replace(result, started_at=start).encode()
        analysis = Analysis.decode(payload)
        self.counts["analysed"] += 1
        self._announce(job.agent, job.utterance, analysis.sentences[announced:], analysis.model)
        if self.animates:
            if begun is None or not self.hub.finish(analysis, now):
                self.hub.feed(analysis, start, now, announce=False)
            self._own.put((analysis.agent, analysis.utterance, start), None)
        document = EmotionMLDocument(analysis.agent, analysis.utterance, analysis.sentences)
        self._publish(self.topics.emotionml(job.agent), document.encode())
        self._publish(self.topics.analysis(job.agent), payload)
        self._settle(job.agent, job.utterance, analysed=True)
        self._log_utterance(job, analysis, analysis_ms)

    def _announce(
        self, agent: str, utterance: str, sentences: Sequence[SentenceAnalysis], model: str
    ) -> None:
        """Sentences are ready: an ``emotion`` event each, and a sentence message to viewers."""
        for s in sentences:
            event = SentenceEmotion(
                agent,
                utterance,
                s.index,
                s.start,
                s.end,
                s.magnitudes,
                model,
                confidence=s.confidence,
            )
            self._publish(self.topics.emotion(agent), event.encode())
        if self.animates and sentences:
            self.hub.announce(agent, utterance, sentences, time.time())

    # streams --------------------------------------------------------------------------------
    def _stream_grew(self, agent: str, utterance: str) -> None:
        if self.streams is not None and self._tg is not None:
            self._perform(self.streams.grew(agent, utterance, time.time()))

    def _stream_ended(self, job: AnalyzeSamples) -> None:
        if self.streams is not None and self._tg is not None:
            self._perform(self.streams.ended(job))

    def _stream_failed(self, agent: str | None, utterance: str | None) -> None:
        """A stream's input was rejected (its one error event is out)."""
        if self.streams is not None and agent is not None and utterance is not None:
            self._perform(self.streams.rejected(agent, utterance))

    def _perform(self, actions: Sequence[StreamAction], analysis_ms: float = 0.0) -> None:
        """Do what the stream core decided, in its order; ``analysis_ms`` is the cost of the
        look that produced them."""
        now = time.time()
        for action in actions:
            match action:
                case BeginFace():
                    start = self.hub.begin(action.agent, action.utterance, action.start, now)
                    if self.streams is not None:
                        self.streams.begun(action.stream, start)
                case ExtendFace():
                    self.hub.extend(
                        action.agent,
                        action.utterance,
                        now,
                        sentences=action.sentences,
                        envelope_db=action.envelope_db,
                        visemes=action.visemes,
                    )
                case AbandonFace():
                    self.hub.abandon(action.agent, action.utterance, now)
                case RunLook():
                    self._run_look(action)
                case CancelLook():
                    running = self._looks.pop(action.look_id, None)
                    if running is not None:
                        running.task.cancel()
                case RunEnvelope() if self.streams is not None:
                    # On the loop, at once: the mouth of a chunk plays start_delay_s after it
                    # arrives, and a hop to a thread and back cost it that time under load.
                    levels = envelope_levels(action.job)
                    self._perform(self.streams.enveloped(action.stream, action.job, levels))
                case RunVisemes():
                    self._run_visemes(action)
                case Announce():
                    self._announce(action.agent, action.utterance, action.sentences, action.model)
                case Reject():
                    self._reject(action.error)
                case KeepAudio():
                    self.audio.put(action.agent, action.utterance, action.wav)
                case Finish():
                    self._analysed(
                        action.job,
                        action.analysis,
                        analysis_ms,
                        announced=action.announced,
                        begun=action.begun,
                    )
                case Closed():
                    pass  # the core forgot the stream; the shell holds nothing of it

    def _run_visemes(self, action: RunVisemes) -> None:
        """Hand a viseme step to the helper thread; its frames come back to the loop.

        Off the loop, unlike the envelope: a step costs a few hundred microseconds of numpy per
        chunk, and at real-time pace a frame is due 47.5 ms after it can be computed (the start
        delay less the estimator's lookahead), slack enough for the hop.
        """
        if self._viseme_pool is None:
            return
        future = asyncio.get_running_loop().run_in_executor(
            self._viseme_pool, viseme_frames, action.job
        )
        future.add_done_callback(functools.partial(self._visemed, action))

    def _visemed(self, action: RunVisemes, future: asyncio.Future[bytes]) -> None:
        if future.cancelled() or self.streams is None:
            return
        error = future.exception()
        if error is not None:  # a bug: that stream's streamed lips end, the rest goes on
            log.error("viseme step of stream %d failed", action.stream, exc_info=error)
        frames = None if error is not None else future.result()
        try:
            self._perform(self.streams.visemed(action.stream, action.job, frames))
        except Exception:
            log.exception("animating the visemes of stream %d failed", action.stream)

    def _run_look(self, action: RunLook) -> None:
        if self._tg is None:
            return
        look = action.look
        running = _Look(look.agent)
        running.task = self._tg.create_task(
            self._look(action, running), name=f"look {look.agent}/{look.utterance}"[:200]
        )
        self._looks[action.look_id] = running
        running.task.add_done_callback(lambda _: self._look_gone(action.look_id, running))

    async def _look(self, action: RunLook, running: _Look) -> None:
        """Run one look at a stream and tell the core how it went."""
        running.started = True
        ex, core, look = self.executor, self.streams, action.look
        if ex is None or core is None:
            return
        t0 = time.perf_counter()
        try:
            scan = await ex.look(look)
            sentences = ex.predict_sentences(scan.extraction, look.agent, look.utterance)
        except InputRejected as exc:
            actions = core.look_failed(action.look_id, exc)
        except Exception as exc:  # a bug: keep running, tell the sender
            log.exception("analysis of stream %s/%s failed", look.agent, look.utterance)
            actions = core.look_crashed(action.look_id, type(exc).__name__)
        else:
            actions = core.looked(action.look_id, scan, sentences, ex.model_id)
        try:
            self._perform(actions, (time.perf_counter() - t0) * 1000.0)
        except Exception:
            log.exception("publishing stream %s/%s failed", look.agent, look.utterance)

    def _look_gone(self, look_id: int, running: _Look) -> None:
        if self._looks.get(look_id) is running:
            del self._looks[look_id]
        if not running.started and self.executor is not None:
            # Cancelled before it ran, so the executor never saw it: give its place back here.
            self.executor.admission.release(running.agent)

    def _log_utterance(self, job: Job, analysis: Analysis, analysis_ms: float) -> None:
        parts = []
        for s in analysis.sentences:
            mags = " ".join(f"{k}={v:.2f}" for k, v in s.magnitudes.to_json(2).items())
            parts.append(f"[{s.start:.2f}-{s.end:.2f}s {mags}]")
        log.info(
            "utterance %s/%s %.2f s, %d sentence%s %s, analysis %.0f ms",
            job.agent,
            job.utterance,
            analysis.duration,
            len(analysis.sentences),
            "" if len(analysis.sentences) == 1 else "s",
            " ".join(parts) or "(no speech)",
            analysis_ms,
            extra={
                "fields": {
                    "event": "utterance",
                    "agent": job.agent,
                    "utterance": job.utterance,
                    "duration_s": round(analysis.duration, 3),
                    "sentences": [s.to_json() for s in analysis.sentences],
                    "analysis_ms": round(analysis_ms, 1),
                    "model": analysis.model,
                }
            },
        )

    def _analysis_in(self, analysis: Analysis) -> None:
        self.counts["analyses_in"] += 1
        if not self.animates:
            return
        start = analysis.started_at
        if start is not None and (analysis.agent, analysis.utterance, start) in self._own:
            return  # our own analysis, already animated
        self.hub.feed(analysis, start if start is not None else time.time(), time.time())

    # frames -------------------------------------------------------------------------------------
    @property
    def frames_late(self) -> int:
        """Ticks sent more than a frame late or skipped over (see :mod:`.ticker`)."""
        return self.ticker.frames_late if self.ticker is not None else 0

    async def _ticker(self) -> None:
        last = time.perf_counter()

        def sent(_: TickTimes) -> None:
            nonlocal last
            now = time.perf_counter()
            self.intervals_ms.append((now - last) * 1000.0)
            last = now

        self.ticker = Ticker(self.frames, self.config.animation.fps, on_tick=sent)
        await self.ticker.run(self._stop)

    async def _janitor(self) -> None:
        cfg = self.config
        while not self._stop.is_set():
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), 1.0)
            loop_now = asyncio.get_running_loop().time()
            for exc in self.assembler.expire(loop_now, cfg.inputs.stream_idle_s):
                self._reject(exc)
                self._stream_failed(exc.agent, exc.utterance)
            now = time.time()
            try:
                self.hub.prune(now)
            except Exception:
                log.exception("engine prune failed")
            self.hub.forget_idle(now, cfg.animation.agent_idle_s)

    # health -------------------------------------------------------------------------------------
    def health(self) -> dict[str, Any]:
        """The ``/healthz`` body."""
        ex = self.executor
        period_ms = 1000.0 / self.config.animation.fps
        errors = sorted(abs(i - period_ms) for i in self.intervals_ms)
        p99 = errors[int(0.99 * (len(errors) - 1))] if errors else None
        return {
            "status": "ok" if self.connected else "degraded",
            "version": __version__,
            "role": self.config.bridge.role,
            "client_id": self.config.mqtt.client_id,
            "broker_connected": self.connected,
            "protocol": self.config.mqtt.protocol,
            "fps": self.config.animation.fps,
            "agents": sorted(self.hub.agents),
            "viewers": sum(o.watchers(a) for o in self.outputs for a in self.hub.agents),
            "queues": {
                "analysis_total": ex.admission.total if ex else 0,
                "analysis_per_agent": ex.admission.depths() if ex else {},
                "analysis_limit_total": self.config.analysis.max_queue_total,
                "analysis_limit_per_agent": self.config.analysis.max_queue_per_agent,
                "streams_open": len(self.assembler),
                "outbox": len(self.link.outbox),
                "outbox_dropped": self.link.dropped,
            },
            "workers": len(ex.worker_pids()) if ex else 0,
            "worker_crashes": ex.crashes if ex else 0,
            "worker_timeouts": ex.timeouts if ex else 0,
            "analysis_refused_waits": ex.refused_waits if ex else 0,
            "analysis_expected_wait_s": round(ex.expected_wait_s(), 2) if ex else 0.0,
            "model": ex.model_id if ex else None,
            "counts": dict(self.counts),
            "frame_interval_error_p99_ms": None if p99 is None else round(p99, 2),
            **self._viewer_totals(),
            "outputs": self.frames.counters(),
            "frames_late": self.frames_late,
            # Live asyncio tasks: a leak shows as a count that keeps growing.
            "tasks": len(asyncio.all_tasks()),
            "uptime_s": round(time.time() - self.started, 1),
        }

    def _viewer_totals(self) -> dict[str, int]:
        """The WebSocket viewers' totals since start, as /healthz has always shown them."""
        for output in self.outputs:
            if isinstance(output, ViewerFanout):
                counts = output.counters()
                return {k: counts[k] for k in VIEWER_COUNTERS}
        return dict.fromkeys(VIEWER_COUNTERS, 0)


@dataclasses.dataclass(eq=False)
class _Look:
    """A look's task; ``started`` once it reached the executor (which then gives its queue
    place back)."""

    agent: str
    started: bool = False
    task: asyncio.Task[None] = dataclasses.field(init=False)
