"""Every setting of the bridge, in sections, from defaults, a TOML file, the environment and flags.

A section is a frozen dataclass, validated once when it is made, so the rest of the service
never re-checks a setting. :class:`BridgeConfig` holds one of each: ``[bridge]``, ``[mqtt]``,
``[inputs]``, ``[analysis]``, ``[animation]``, ``[http]``, ``[log]``, and one ``[outputs.NAME]``
per registered output. A setting has three spellings, all derived from its section and field::

    TOML           [outputs.render]        flag   --set outputs.render.fps=20
                   fps = 20                       (the common ones also have their own flag)
    environment    EMOMORPH_OUTPUTS_RENDER_FPS=20

Precedence (later wins): defaults < TOML file (``--config FILE.toml`` or ``EMOMORPH_CONFIG``) <
environment < flags. :func:`load_config` does the merge.

Outputs are open: an output module registers its settings dataclass under its name with
:func:`register_output_settings`, and its section, variables and ``--set`` keys exist from then
on; ``config.outputs.get(ThatSettings)`` returns the loaded instance. Nothing here names an
output except the two built in (``websocket``, ``render``).

The animation layers are open the same way: each configurable layer declares its settings type
in :data:`agent_bridge.animation.layers.LAYER_SETTINGS`, and ``[animation.NAME]`` (e.g.
``[animation.eyes]``, ``EMOMORPH_ANIMATION_EYES_REST_RATE``, ``--set animation.eyes.rest_rate=12``)
exists from then on. One agent may differ: ``[animation.agents.AGENT.NAME]`` (TOML) or ``--set
animation.agents.AGENT.NAME.KEY=VALUE`` overrides some keys of that layer for that agent only,
over the ``[animation.NAME]`` values from every source. ``config.layers.for_agent(agent)`` is
what an engine of that agent is given.

Old flat names (TOML ``fps = 30``, ``EMOMORPH_FPS``, a ``[bridge]`` table of flat keys) still
load, each with a :class:`ConfigDeprecationWarning` naming its new key (:data:`LEGACY_KEYS`).

Rules this file keeps:
- a key, its variable and its ``--set`` name come from the dataclass field, never typed twice;
- every invalid value raises one :class:`~agent_bridge.errors.ConfigError` naming the key (and,
  for a value of the wrong type, where it came from);
- a typo is an error, not a silent default: an unknown TOML key or an unknown
  ``EMOMORPH_<SECTION>_*`` variable is refused.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import socket
import tomllib
import types
import typing
import warnings
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, TypeVar
from urllib.parse import unquote, urlsplit

from agent_bridge.errors import ConfigError
from schemas import DEFAULT_PREFIX, MAX_WAV_BYTES, PROFILES, validate_id
from schemas.errors import SchemaError

Role = Literal["all", "analyze", "animate"]
Protocol = Literal["5", "3.1.1"]
Antialias = Literal["auto", "msaa", "fxaa", "none"]
ROLES: tuple[str, ...] = typing.get_args(Role)
#: Highest frame rate accepted (frames are sent whole to every viewer at this rate).
MAX_FPS = 120.0
#: Highest MJPEG frame rate accepted (each frame is a render and a JPEG encode on the CPU).
MAX_RENDER_FPS = 60.0
#: Largest side of an MJPEG frame (morph_gpu.mjpeg.MAX_STREAM_SIDE; a memory bound per size).
MAX_RENDER_SIDE = 1024
ENV_PREFIX = "EMOMORPH_"
#: The variable naming the settings file.
CONFIG_ENV = f"{ENV_PREFIX}CONFIG"
#: The viewer shipped with the repository (``viewer/`` beside the packages).
DEFAULT_VIEWER_ROOT = Path(__file__).resolve().parents[1] / "viewer"

S = TypeVar("S")


class ConfigDeprecationWarning(FutureWarning):
    """An old setting name was used; the message names the new one.

    A :class:`FutureWarning` (shown by default), since the people who write settings files are
    the users of the program, not developers importing it.
    """


def _default_client_id() -> str:
    # Stable across restarts on one host, so the broker keeps this bridge's persistent session.
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"emomorph-{host or 'bridge'}"[:64]


def _positive(section: object, *names: str) -> None:
    for name in names:
        if getattr(section, name) <= 0:
            raise ConfigError(f"{_section_name(type(section))}.{name} must be positive")


# --- sections --------------------------------------------------------------------------------


@dataclass(frozen=True)
class BridgeSettings:
    """``[bridge]``: what this process does."""

    role: Role = "all"
    """``all``, ``analyze`` (audio in, analysis out) or ``animate`` (analysis in, frames out)."""

    def __post_init__(self) -> None:
        if self.role not in ROLES:
            raise ConfigError(f"bridge.role must be one of {', '.join(ROLES)}, got {self.role!r}")


@dataclass(frozen=True)
class MqttSettings:
    """``[mqtt]``: the broker connection and the topics. Times are seconds."""

    broker_url: str = "mqtt://127.0.0.1:1883"
    """``mqtt://HOST[:PORT]`` or ``mqtts://HOST[:PORT]`` (TLS, default port 8883); user and
    password may be given in the URL."""
    username: str | None = None
    password: str | None = None
    ca_file: str | None = None
    """CA bundle for ``mqtts://`` (system CAs when unset)."""
    cert_file: str | None = None
    """Client certificate for mutual TLS."""
    key_file: str | None = None
    tls_insecure: bool = False
    """Skip server hostname verification (test brokers only)."""
    client_id: str = field(default_factory=_default_client_id)
    """Stable MQTT client id: the broker keys the persistent session on it."""
    prefix: str = DEFAULT_PREFIX
    protocol: Protocol = "5"
    """MQTT protocol: ``5`` (default) or ``3.1.1``."""
    session_expiry_s: int = 3600
    """MQTT 5 session expiry: how long the broker keeps queued utterances while we are away
    (plain subscriptions; see ``shared_session_expiry_s`` for shared ones)."""
    shared_session_expiry_s: int = 0
    """MQTT 5 session expiry when audio comes through a shared subscription: a member that
    crashes stops taking a share this soon after the broker notices (0: at once)."""
    shutdown_drain_s: float = 5.0
    """With shared subscriptions, on SIGTERM: after unsubscribing, utterances already taken are
    finished for up to this long before the session ends (the rest get ``shutdown`` events)."""
    keepalive_s: int = 30
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 30.0
    queue: int = 10_000
    """Incoming messages held by the MQTT client before the bridge reads them."""
    shared_subscription: bool | None = None
    """Take audio through ``$share/emomorph/...`` (MQTT 5 only) so N bridges split the work.
    Unset: by role, shared for ``analyze`` and not for ``all`` (docs/RELIABILITY.md)."""

    def __post_init__(self) -> None:
        parse_broker_url(self.broker_url)
        if self.protocol not in typing.get_args(Protocol):
            raise ConfigError(f"mqtt.protocol must be 5 or 3.1.1, got {self.protocol!r}")
        try:
            validate_id(self.client_id)
        except SchemaError as exc:
            raise ConfigError(f"mqtt.client_id: {exc}") from None
        try:
            for level in self.prefix.split("/"):
                validate_id(level)
        except SchemaError as exc:
            raise ConfigError(f"mqtt.prefix: {exc}") from None
        _positive(self, "session_expiry_s", "keepalive_s", "queue")
        if self.shared_session_expiry_s < 0:
            raise ConfigError("mqtt.shared_session_expiry_s must be >= 0")
        if not 0.0 <= self.shutdown_drain_s <= 600.0:
            raise ConfigError("mqtt.shutdown_drain_s must be in 0..600")
        _positive(self, "reconnect_min_s", "reconnect_max_s")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ConfigError("mqtt.reconnect_max_s must be >= mqtt.reconnect_min_s")

    @property
    def broker(self) -> BrokerAddress:
        return parse_broker_url(self.broker_url)


@dataclass(frozen=True)
class InputSettings:
    """``[inputs]``: limits on audio arriving over MQTT (sizes are security limits)."""

    max_wav_bytes: int = MAX_WAV_BYTES
    max_streams_per_agent: int = 4
    """Streamed utterances of one agent open at once."""
    max_streams_total: int = 64
    stream_idle_s: float = 30.0
    """A stream with no chunk for this long is dropped with a ``timeout`` error."""
    duplicate_window_s: float = 3600.0
    """An analysed utterance id is remembered this long; its audio arriving again within it (a
    QoS 1 redelivery after a reconnect or broker restart) is not analysed again."""
    duplicate_ids: int = 10_000
    """Utterance ids remembered at most for duplicate detection (the oldest is forgotten)."""

    def __post_init__(self) -> None:
        _positive(self, "max_wav_bytes", "max_streams_per_agent", "max_streams_total")
        _positive(self, "stream_idle_s", "duplicate_window_s", "duplicate_ids")


@dataclass(frozen=True)
class AnalysisSettings:
    """``[analysis]``: the worker processes that turn audio into magnitudes."""

    workers: int = 0
    """Analysis processes; 0 means one per CPU core."""
    max_queue_per_agent: int = 8
    """Utterances of one agent waiting or in analysis; one more is rejected as ``overloaded``."""
    max_queue_total: int = 64
    timeout_s: float = 30.0
    """Longest analysis of one utterance, from the moment a worker takes it, before it is
    reported as ``timeout`` (and its worker replaced)."""
    max_wait_s: float = 30.0
    """Longest wait for a worker: an utterance expected to wait longer (the jobs ahead per
    worker times the recent mean analysis time) is refused at once as ``overloaded``, and one
    still waiting after it is refused then."""
    adapt: bool = True
    """Per-agent speaker adaptation of the predictor."""

    def __post_init__(self) -> None:
        if self.workers < 0:
            raise ConfigError("analysis.workers must be >= 0 (0 = one per core)")
        _positive(self, "max_queue_per_agent", "max_queue_total", "timeout_s", "max_wait_s")

    @property
    def worker_count(self) -> int:
        """Analysis processes to start (``workers``, or the CPU count)."""
        return self.workers or max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class AnimationSettings:
    """``[animation]``: the face's clock and the agents it keeps."""

    fps: float = 30.0
    """Frames per second of every frame stream."""
    start_delay_s: float = 0.1
    """Without a playback event, an utterance starts this long after its analysis is ready, so
    every bridge that animates the agent has the analysis before its first frame."""
    profile: str = "emotion"
    """Rig profile for viewers (and the server-side render) that do not ask for one."""
    max_agents: int = 1000
    """Agents animated at once; past it the least recently active one without viewers is
    forgotten."""
    agent_idle_s: float = 600.0
    """An agent with no analysis and no viewer for this long is forgotten."""

    def __post_init__(self) -> None:
        if not 1.0 <= self.fps <= MAX_FPS:
            raise ConfigError(f"animation.fps must be in 1..{MAX_FPS:g}, got {self.fps}")
        if self.profile not in PROFILES:
            raise ConfigError(f"animation.profile must be one of {', '.join(PROFILES)}")
        if not 0.0 <= self.start_delay_s <= 10.0:
            raise ConfigError("animation.start_delay_s must be in 0..10")
        _positive(self, "max_agents", "agent_idle_s")


@dataclass(frozen=True)
class HttpSettings:
    """``[http]``: the one port (viewer, WebSocket, MJPEG, health) and who may use it."""

    host: str = "127.0.0.1"
    port: int = 8765
    """0: any free port (tests)."""
    token: str | None = None
    """When set, ``/ws``, ``/audio`` and ``/render`` need ``?token=`` (or ``Authorization:
    Bearer``)."""
    origins: tuple[str, ...] = ()
    """Allowed ``Origin`` headers for WebSockets; empty means this server's own origins
    (``http://127.0.0.1:PORT``, ``http://localhost:PORT``) and clients without one; ``*`` any."""
    viewer_root: str = str(DEFAULT_VIEWER_ROOT)
    """The viewer's files, served at ``/``."""
    prebuild_face: bool = False
    """Build the default face for ``/models/face.glb`` at startup rather than on first request
    (it takes seconds of CPU; the demo turns this on)."""
    audio_cache_utterances: int = 8
    """Utterances per agent whose audio ``/audio/{agent}/{utterance}.wav`` can serve."""
    audio_cache_bytes: int = 64 << 20

    def __post_init__(self) -> None:
        if not 0 <= self.port < 65536:
            raise ConfigError(f"http.port must be in 0..65535 (0: any free port), got {self.port}")
        _positive(self, "audio_cache_utterances", "audio_cache_bytes")

    def allowed_origins(self, port: int | None = None) -> list[str | None] | None:
        """Origins accepted on the WebSocket handshake (``None`` in the list: no Origin header,
        as non-browser clients send), or ``None`` for no check (``*``).

        Args:
            port: the bound HTTP port, when ``port`` is 0.
        """
        if "*" in self.origins:
            return None
        if self.origins:
            return [*self.origins, None]
        bound = port or self.port
        own = [f"http://{h}:{bound}" for h in ("127.0.0.1", "localhost", self.host)]
        return [*dict.fromkeys(own), None]


@dataclass(frozen=True)
class LogSettings:
    """``[log]``: what the process writes to stderr."""

    json: bool = False
    """One JSON object per line."""
    level: str = "INFO"


@dataclass(frozen=True)
class WebSocketSettings:
    """``[outputs.websocket]``: weight frames to browser viewers on ``/ws/{agent}``."""

    max_viewers: int = 4000
    max_viewers_per_agent: int = 2000
    buffer_bytes: int = 64 * 1024
    """A viewer whose unsent bytes exceed this skips frames until it catches up (latest wins)."""
    sentence_queue: int = 16
    """Sentence messages held per viewer; the oldest is dropped when full."""
    ping_interval_s: float = 20.0
    ping_timeout_s: float = 20.0

    def __post_init__(self) -> None:
        _positive(self, "max_viewers", "max_viewers_per_agent", "buffer_bytes", "sentence_queue")
        _positive(self, "ping_interval_s", "ping_timeout_s")


@dataclass(frozen=True)
class RenderSettings:
    """``[outputs.render]``: the face rendered on the server, ``GET /render/{agent}.mjpeg``."""

    enabled: bool = False
    """Render the default face on the server and stream it as MJPEG (needs EGL; see
    docs/BRIDGE.md). Off: ``/render/...`` answers 404."""
    size: str = "320x320"
    """Frame size, ``N`` or ``WxH``, each side 16..1024 pixels."""
    fps: float = 15.0
    """Frames per second (each watched agent is rendered once per frame, whatever the number of
    clients)."""
    quality: int = 80
    """JPEG quality, 1..95."""
    antialias: Antialias = "auto"
    """``auto`` (a post-process edge filter on a software rasteriser such as llvmpipe, where MSAA
    is shaded per sample on the CPU; MSAA on a GPU), ``msaa``, ``fxaa`` (the edge filter) or
    ``none``."""
    samples: int = 4
    """MSAA samples when the render uses MSAA (0: none; on a software rasteriser 4x MSAA makes a
    frame of the default face 3 to 4 times dearer)."""
    max_clients: int = 16
    """MJPEG clients at once (all agents together); one more is answered 503."""
    buffer_bytes: int = 64 * 1024
    """A client whose unsent bytes exceed this skips frames until it catches up."""

    def __post_init__(self) -> None:
        _ = self.dimensions  # validates size
        if not 1.0 <= self.fps <= MAX_RENDER_FPS:
            raise ConfigError(
                f"outputs.render.fps must be in 1..{MAX_RENDER_FPS:g}, got {self.fps}"
            )
        if not 1 <= self.quality <= 95:
            raise ConfigError(f"outputs.render.quality must be in 1..95, got {self.quality}")
        if self.antialias not in typing.get_args(Antialias):
            raise ConfigError(
                f"outputs.render.antialias must be auto, msaa, fxaa or none, got {self.antialias!r}"
            )
        if self.samples not in (0, 1, 2, 4, 8, 16):
            raise ConfigError(
                f"outputs.render.samples must be 0, 1, 2, 4, 8 or 16, got {self.samples}"
            )
        _positive(self, "max_clients", "buffer_bytes")

    @property
    def dimensions(self) -> tuple[int, int]:
        """``size`` as (width, height) in pixels.

        Raises:
            ConfigError: not ``N`` or ``WxH``, or a side outside 16..:data:`MAX_RENDER_SIDE`.
        """
        width, _, height = self.size.strip().lower().partition("x")
        if not width.isdigit() or not (height or width).isdigit():
            raise ConfigError(f"outputs.render.size must be N or WxH, got {self.size!r}")
        size = (int(width), int(height or width))
        if not all(16 <= side <= MAX_RENDER_SIDE for side in size):
            raise ConfigError(
                f"outputs.render.size sides must be in 16..{MAX_RENDER_SIDE}, got {size}"
            )
        return size


# --- the open set of output sections ---------------------------------------------------------

_OUTPUT_NAME = re.compile(r"^[a-z][a-z0-9_]*$")
_OUTPUT_SETTINGS: dict[str, type[object]] = {}


def register_output_settings(name: str, settings: type[S]) -> type[S]:
    """Give the output ``name`` its ``[outputs.NAME]`` section, read into ``settings``.

    ``settings`` is a frozen dataclass whose every field has a default and whose
    ``__post_init__`` raises :class:`ConfigError` for an invalid value. Call this once, at
    import of the output's module (the module must be imported by ``agent_bridge.outputs``, so
    that :func:`load_config` sees it).

    Raises:
        ValueError: a bad name, not a frozen dataclass, or the name taken by another type (bugs).
    """
    if not _OUTPUT_NAME.match(name):
        raise ValueError(f"output name {name!r} must be lower-case letters, digits and _")
    params = getattr(settings, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise ValueError(f"{settings.__qualname__} must be a frozen dataclass")
    known = _OUTPUT_SETTINGS.get(name)
    if known is not None and known is not settings:
        raise ValueError(f"output {name!r} already has settings {known.__qualname__}")
    _OUTPUT_SETTINGS[name] = settings
    return settings


def registered_outputs() -> dict[str, type[object]]:
    """Every output's settings type by name, after importing ``agent_bridge.outputs`` (whose
    modules register theirs)."""
    import agent_bridge.outputs  # noqa: F401 - registration happens at import

    return dict(_OUTPUT_SETTINGS)


register_output_settings("websocket", WebSocketSettings)
register_output_settings("render", RenderSettings)


# --- the animation layers' sections -----------------------------------------------------------

#: Where one agent's layer overrides live: ``[animation.agents.AGENT.LAYER]``.
AGENTS_SECTION = "animation.agents"


def registered_layers() -> dict[str, type[object]]:
    """Every configurable layer's settings type by layer name
    (:data:`agent_bridge.animation.layers.LAYER_SETTINGS`)."""
    from agent_bridge.animation.layers import LAYER_SETTINGS

    return dict(LAYER_SETTINGS)


@dataclass(frozen=True)
class LayersConfig:
    """The ``[animation.NAME]`` sections of the animation layers, and per-agent overrides.

    Attributes:
        defaults: each registered layer's settings, by layer name.
        agents: per agent id, per layer name, the keys that agent overrides (validated: each
            agent's settings were made once when the config was).
    """

    defaults: Mapping[str, object] = field(
        default_factory=lambda: types.MappingProxyType(
            {name: kind() for name, kind in registered_layers().items()}
        )
    )
    agents: Mapping[str, Mapping[str, Mapping[str, object]]] = field(
        default_factory=lambda: types.MappingProxyType({})
    )

    def __post_init__(self) -> None:
        for agent in self.agents:
            self.for_agent(agent)  # a bad combination fails here, naming the agent's keys

    def for_agent(self, agent: str) -> Mapping[str, object]:
        """The layer settings an engine of ``agent`` is given (``Engine(settings=...)``).

        Raises:
            ConfigError: an override of this agent's is invalid.
        """
        own = self.agents.get(agent)
        if not own:
            return self.defaults
        merged = dict(self.defaults)
        for name, values in own.items():
            current = self.defaults[name]
            merged[name] = _make_layer(
                type(current), {**_values(current), **values}, f"{AGENTS_SECTION}.{agent}.{name}"
            )
        return types.MappingProxyType(merged)

    def get(self, kind: type[S], agent: str | None = None) -> S:
        """The settings of type ``kind`` (for ``agent``, its overrides applied).

        Raises:
            KeyError: ``kind`` is not a registered layer's settings type.
        """
        for value in (self.defaults if agent is None else self.for_agent(agent)).values():
            if type(value) is kind:
                return value
        raise KeyError(f"no layer settings of type {kind.__qualname__}")


def _make_layer(kind: type[S], values: Mapping[str, object], section: str) -> S:
    """A layer's settings; its own validation error (the animation package's ConfigError, a
    ValueError naming ``animation.NAME.KEY``) becomes this package's, naming ``section``."""
    try:
        return kind(**values)
    except ValueError as exc:
        layer = section.rsplit(".", 1)[-1]
        text = str(exc).replace(f"animation.{layer}.", f"{section}.")
        raise ConfigError(text if text.startswith(section) else f"{section}: {text}") from None
    except TypeError as exc:
        raise ConfigError(f"{section}: {exc}") from None


@dataclass(frozen=True)
class OutputsConfig:
    """The ``[outputs.*]`` sections: one settings object per registered output.

    ``config.outputs.get(VmcSettings)`` is typed; the two built-in outputs also have
    :attr:`websocket` and :attr:`render`.
    """

    by_name: Mapping[str, object] = field(
        default_factory=lambda: types.MappingProxyType(
            {name: kind() for name, kind in _OUTPUT_SETTINGS.items()}
        )
    )

    def get(self, kind: type[S]) -> S:
        """The loaded settings of type ``kind``.

        Raises:
            KeyError: ``kind`` is not a registered output's settings type.
        """
        for value in self.by_name.values():
            if type(value) is kind:
                return value
        raise KeyError(f"no output settings of type {kind.__qualname__}")

    @property
    def websocket(self) -> WebSocketSettings:
        return self.get(WebSocketSettings)

    @property
    def render(self) -> RenderSettings:
        return self.get(RenderSettings)


@dataclass(frozen=True)
class BridgeConfig:
    """All settings, by section; see docs/BRIDGE.md for the table with defaults.

    Times are seconds, sizes bytes, rates frames per second. Make one with :func:`load_config`
    (or with sections, in tests); :meth:`updated` returns a copy with some keys changed.
    """

    bridge: BridgeSettings = field(default_factory=BridgeSettings)
    mqtt: MqttSettings = field(default_factory=MqttSettings)
    inputs: InputSettings = field(default_factory=InputSettings)
    analysis: AnalysisSettings = field(default_factory=AnalysisSettings)
    animation: AnimationSettings = field(default_factory=AnimationSettings)
    http: HttpSettings = field(default_factory=HttpSettings)
    log: LogSettings = field(default_factory=LogSettings)
    outputs: OutputsConfig = field(default_factory=OutputsConfig)
    layers: LayersConfig = field(default_factory=LayersConfig)

    @property
    def use_shared_subscription(self) -> bool:
        """Whether audio is subscribed through ``$share/`` (asked for, or by role; MQTT 5)."""
        shared = self.mqtt.shared_subscription
        wanted = self.bridge.role == "analyze" if shared is None else shared
        return wanted and self.mqtt.protocol == "5"

    @property
    def effective_session_expiry_s(self) -> int:
        """The session expiry sent on CONNECT: short when the audio is shared."""
        if self.use_shared_subscription:
            return self.mqtt.shared_session_expiry_s
        return self.mqtt.session_expiry_s

    def updated(self, changes: Mapping[str, object]) -> BridgeConfig:
        """A copy with ``changes`` (dotted keys, e.g. ``{"mqtt.protocol": "3.1.1"}``) applied and
        validated like any other source.

        Raises:
            ConfigError: an unknown key or an invalid value.
        """
        keys = _keys(_output_types(self.outputs))
        grouped: dict[str, dict[str, object]] = {}
        for dotted, value in changes.items():
            spec = _lookup(keys, dotted)
            if spec is None:
                raise ConfigError(f"unknown setting {dotted!r}")
            grouped.setdefault(spec.section, {})[spec.name] = _coerce(spec, value, "code")
        sections: dict[str, object] = {name: getattr(self, name) for name in SECTIONS}
        outputs = dict(self.outputs.by_name)
        layers = dict(self.layers.defaults)
        agents = {agent: dict(own) for agent, own in self.layers.agents.items()}
        for section, values in grouped.items():
            if section.startswith(f"{AGENTS_SECTION}."):
                agent, name = _agent_section(section)
                mine = agents.setdefault(agent, {})
                mine[name] = {**mine.get(name, {}), **values}
            elif section.startswith("outputs."):
                name = section.removeprefix("outputs.")
                outputs[name] = _make(type(outputs[name]), {**_values(outputs[name]), **values})
            elif section.startswith("animation."):
                name = section.removeprefix("animation.")
                current = layers[name]
                layers[name] = _make_layer(type(current), {**_values(current), **values}, section)
            else:
                current = sections[section]
                sections[section] = _make(type(current), {**_values(current), **values})
        return _assemble(sections, outputs, layers, agents)


#: The sections of :class:`BridgeConfig` other than ``outputs``, by name (its field names).
SECTIONS: dict[str, type[object]] = {
    "bridge": BridgeSettings,
    "mqtt": MqttSettings,
    "inputs": InputSettings,
    "analysis": AnalysisSettings,
    "animation": AnimationSettings,
    "http": HttpSettings,
    "log": LogSettings,
}


def _section_name(kind: type[object]) -> str:
    for name, section in SECTIONS.items():
        if section is kind:
            return name
    for name, output in _OUTPUT_SETTINGS.items():
        if output is kind:
            return f"outputs.{name}"
    for name, layer in registered_layers().items():
        if layer is kind:
            return f"animation.{name}"
    return kind.__qualname__


@dataclass(frozen=True)
class BrokerAddress:
    """A parsed broker URL."""

    host: str
    port: int
    tls: bool
    username: str | None
    password: str | None


def parse_broker_url(url: str) -> BrokerAddress:
    """Parse ``mqtt://[user:pass@]HOST[:PORT]`` or ``mqtts://...``.

    Raises:
        ConfigError: another scheme, no host, or a bad port.
    """
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts"):
        raise ConfigError(f"broker URL must start with mqtt:// or mqtts://, got {url!r}")
    if not parts.hostname:
        raise ConfigError(f"broker URL has no host: {url!r}")
    try:
        port = parts.port
    except ValueError:
        raise ConfigError(f"broker URL has a bad port: {url!r}") from None
    tls = parts.scheme == "mqtts"
    return BrokerAddress(
        parts.hostname,
        port or (8883 if tls else 1883),
        tls,
        unquote(parts.username) if parts.username else None,
        unquote(parts.password) if parts.password else None,
    )


def parse_host_port(value: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8765`` for IPv6) to a pair.

    Raises:
        ConfigError: no port or a bad one.
    """
    host, sep, port = value.rpartition(":")
    if not sep or not port.isdigit():
        raise ConfigError(f"expected HOST:PORT, got {value!r}")
    return host.strip("[]") or "127.0.0.1", int(port)


# --- keys: every setting's dotted name, variable and type ------------------------------------


@dataclass(frozen=True)
class Key:
    """One setting: ``section`` (``mqtt``, ``outputs.render``), field ``name`` and its type."""

    section: str
    name: str
    hint: object

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.name}"

    @property
    def env(self) -> str:
        return ENV_PREFIX + self.dotted.replace(".", "_").upper()

    @property
    def toml(self) -> str:
        return f"[{self.section}] {self.name}"


def _section_keys(section: str, kind: type[object]) -> Iterator[Key]:
    hints = typing.get_type_hints(kind)
    for f in dataclasses.fields(kind):  # type: ignore[arg-type]
        yield Key(section, f.name, hints[f.name])


def _keys(outputs: Mapping[str, type[object]]) -> dict[str, Key]:
    """Every key by dotted name, for the given output registry."""
    keys: dict[str, Key] = {}
    for section, kind in SECTIONS.items():
        keys.update((k.dotted, k) for k in _section_keys(section, kind))
        if section == "animation":
            for name, layer in registered_layers().items():
                keys.update((k.dotted, k) for k in _section_keys(f"animation.{name}", layer))
    for name, kind in outputs.items():
        keys.update((k.dotted, k) for k in _section_keys(f"outputs.{name}", kind))
    return keys


def _agent_section(section: str) -> tuple[str, str]:
    """``animation.agents.AGENT.LAYER`` as (agent, layer); the agent id may hold dots."""
    agent, _, layer = section.removeprefix(f"{AGENTS_SECTION}.").rpartition(".")
    return agent, layer


def _lookup(keys: Mapping[str, Key], dotted: str) -> Key | None:
    """The key named ``dotted``: a fixed one, or one agent's layer override
    (``animation.agents.AGENT.LAYER.KEY``, the agent id checked here); ``None`` if neither.

    Raises:
        ConfigError: an override for an agent id that cannot be one.
    """
    key = keys.get(dotted)
    if key is not None or not dotted.startswith(f"{AGENTS_SECTION}."):
        return key
    section, _, name = dotted.rpartition(".")
    agent, layer = _agent_section(section)
    spec = keys.get(f"animation.{layer}.{name}")
    if not agent or spec is None:
        return None
    try:
        validate_id(agent)
    except SchemaError as exc:
        raise ConfigError(f"{AGENTS_SECTION}.{agent}: not an agent id: {exc}") from None
    return Key(section, name, spec.hint)


def _output_types(outputs: OutputsConfig) -> dict[str, type[object]]:
    return {name: type(value) for name, value in outputs.by_name.items()}


def setting_keys(outputs: Mapping[str, type[object]] | None = None) -> list[Key]:
    """Every setting, in section order (for documentation and tests)."""
    return list(_keys(registered_outputs() if outputs is None else outputs).values())


#: Old flat names (TOML keys, ``EMOMORPH_`` + the name in upper case, flags) and the keys they
#: became. They still load, with a :class:`ConfigDeprecationWarning`.
LEGACY_KEYS: dict[str, tuple[str, ...]] = {
    "role": ("bridge.role",),
    **{
        old: (f"mqtt.{old}",)
        for old in (
            "broker_url",
            "username",
            "password",
            "ca_file",
            "cert_file",
            "key_file",
            "tls_insecure",
            "client_id",
            "prefix",
            "protocol",
            "session_expiry_s",
            "keepalive_s",
            "reconnect_min_s",
            "reconnect_max_s",
            "shared_subscription",
            "shared_session_expiry_s",
            "shutdown_drain_s",
        )
    },
    "broker": ("mqtt.broker_url",),
    "mqtt_queue": ("mqtt.queue",),
    **{
        old: (f"inputs.{old}",)
        for old in (
            "max_wav_bytes",
            "max_streams_per_agent",
            "max_streams_total",
            "stream_idle_s",
            "duplicate_window_s",
            "duplicate_ids",
        )
    },
    **{old: (f"analysis.{old}",) for old in ("workers", "max_queue_per_agent", "max_queue_total")},
    "analysis_timeout_s": ("analysis.timeout_s",),
    "adapt": ("analysis.adapt",),
    **{
        old: (f"animation.{old}",)
        for old in ("fps", "start_delay_s", "profile", "max_agents", "agent_idle_s")
    },
    "http_host": ("http.host",),
    "http_port": ("http.port",),
    "http": ("http.host", "http.port"),  # "HOST:PORT"
    **{
        old: (f"http.{old}",)
        for old in (
            "token",
            "origins",
            "viewer_root",
            "prebuild_face",
            "audio_cache_utterances",
            "audio_cache_bytes",
        )
    },
    **{
        old: (f"outputs.websocket.{old}",)
        for old in (
            "max_viewers",
            "max_viewers_per_agent",
            "sentence_queue",
            "ping_interval_s",
            "ping_timeout_s",
        )
    },
    # One buffer bound served both viewers and MJPEG clients; each output has its own now.
    "viewer_buffer_bytes": ("outputs.websocket.buffer_bytes", "outputs.render.buffer_bytes"),
    "render": ("outputs.render.enabled",),
    **{
        f"render_{new}": (f"outputs.render.{new}",)
        for new in ("size", "fps", "quality", "antialias", "samples", "max_clients")
    },
    "log_json": ("log.json",),
    "log_level": ("log.level",),
}

_PROTOCOL_ALIASES = {"4": "3.1.1", "311": "3.1.1", "v311": "3.1.1", "3": "3.1.1", "v5": "5"}
_PROTOCOL_ALIASES["5.0"] = "5"


# --- values ------------------------------------------------------------------------------------


def _bool(value: object) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"not a boolean: {value!r}")


def _number(value: object, kind: type[int] | type[float]) -> int | float:
    if isinstance(value, bool) or not isinstance(value, int | float | str):
        raise ValueError("not a number")  # noqa: TRY004 - reported as a bad setting, not a bug
    number = kind(value)
    if isinstance(number, float) and not math.isfinite(number):
        raise ValueError("not a finite number")
    return number


def _strings(value: object) -> tuple[str, ...]:
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    if isinstance(value, list | tuple) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ValueError("expected a list of strings")


def _text(value: object) -> str:
    if isinstance(value, dict | list | tuple):
        raise ValueError("expected a string")  # noqa: TRY004 - reported as a bad setting
    return str(value)


def _coerce(key: Key, value: object, source: str) -> object:
    """Turn a value from TOML, the environment, a flag or code into the key's type."""
    hint = key.hint
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (types.UnionType, typing.Union) and type(None) in args:
        if value is None:
            return None
        hint = next(a for a in args if a is not type(None))
    elif value is None:
        raise ConfigError(f"{key.dotted} ({source}): must not be empty")
    try:
        if hint is bool:
            return _bool(value)
        if hint is int:
            return _number(value, int)
        if hint is float:
            return _number(value, float)
        if typing.get_origin(hint) is tuple:
            return _strings(value)
        text = _text(value)
    # TypeError: a TOML table for a number; OverflowError: inf or nan for an integer.
    except (ValueError, TypeError, OverflowError) as exc:
        raise ConfigError(f"{key.dotted} ({source}): {exc}") from None
    if key.dotted == "mqtt.protocol":
        return _PROTOCOL_ALIASES.get(text, text)
    return text


def _values(section: object) -> dict[str, object]:
    return {f.name: getattr(section, f.name) for f in dataclasses.fields(section)}  # type: ignore[arg-type]


def _make(kind: type[S], values: Mapping[str, object]) -> S:
    try:
        return kind(**values)
    except TypeError as exc:  # a registered type whose field lacks a default, say
        raise ConfigError(f"{_section_name(kind)}: {exc}") from None


# --- sources -----------------------------------------------------------------------------------


@dataclass
class _Layer:
    """The values one source gives, by dotted key: old names first, so a new one wins."""

    source: str
    legacy: dict[str, object] = field(default_factory=dict)
    values: dict[str, object] = field(default_factory=dict)

    def add_legacy(self, old: str, value: object, spelled: str, new_spelling: str) -> None:
        warnings.warn(
            f"{self.source}: {spelled} is deprecated; use {new_spelling}",
            ConfigDeprecationWarning,
            stacklevel=2,
        )
        targets = LEGACY_KEYS[old]
        if old == "http":
            try:
                host, port = parse_host_port(_text(value))
            except (ConfigError, ValueError) as exc:
                raise ConfigError(f"{self.source}: http: {exc}") from None
            self.legacy.update({"http.host": host, "http.port": port})
        else:
            self.legacy.update(dict.fromkeys(targets, value))

    def merged(self) -> dict[str, object]:
        return {**self.legacy, **self.values}


def _legacy_spelling(old: str, keys: Mapping[str, Key], how: Callable[[Key], str]) -> str:
    return " and ".join(how(keys[new]) for new in LEGACY_KEYS[old])


def read_toml(path: str | Path, outputs: Mapping[str, type[object]] | None = None) -> _Layer:
    """The settings of a TOML file.

    Raises:
        ConfigError: unreadable, not TOML, or an unknown section or key.
    """
    registry = registered_outputs() if outputs is None else outputs
    keys = _keys(registry)
    layer = _Layer(f"config file {path}")
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file {path}: {exc}") from None

    def unknown(what: str) -> ConfigError:
        return ConfigError(f"config file {path}: unknown setting {what}")

    def legacy(name: str, value: object, spelled: str) -> None:
        if name not in LEGACY_KEYS:
            raise unknown(spelled)
        layer.add_legacy(name, value, spelled, _legacy_spelling(name, keys, lambda k: k.toml))

    def table(section: str, body: Mapping[str, object]) -> None:
        for key, value in body.items():
            dotted = f"{section}.{key.replace('-', '_')}"
            if dotted not in keys:
                raise unknown(f"[{section}] {key}")
            layer.values[dotted] = value

    layers = registered_layers()

    def agent_tables(agents: Mapping[str, object]) -> None:
        # [animation.agents.AGENT.LAYER]: some keys of one layer for one agent.
        known = ", ".join(sorted(layers))
        for agent, by_layer in agents.items():
            if not isinstance(by_layer, dict):
                raise ConfigError(
                    f"config file {path}: [animation.agents.{agent}] must hold tables "
                    f"of layers ({known})"
                )
            for name, body in by_layer.items():
                if name.replace("-", "_") not in layers or not isinstance(body, dict):
                    raise ConfigError(
                        f"config file {path}: [animation.agents.{agent}.{name}] is not a "
                        f"layer ({known})"
                    )
                for key, value in body.items():
                    dotted = f"{AGENTS_SECTION}.{agent}.{name.replace('-', '_')}."
                    dotted += key.replace("-", "_")
                    if _lookup(keys, dotted) is None:
                        raise unknown(f"[animation.agents.{agent}.{name}] {key}")
                    layer.values[dotted] = value

    for key, value in data.items():
        name = key.replace("-", "_")
        if name == "outputs" and isinstance(value, dict):
            for output, body in value.items():
                if output not in registry or not isinstance(body, dict):
                    known = ", ".join(sorted(registry))
                    raise ConfigError(
                        f"config file {path}: [outputs.{output}] is not an output ({known})"
                    )
                table(f"outputs.{output}", body)
        elif name == "bridge" and isinstance(value, dict):
            # [bridge] used to hold every flat key; its own keys now are BridgeSettings'.
            for inner, inner_value in value.items():
                inner_name = inner.replace("-", "_")
                if f"bridge.{inner_name}" in keys:
                    layer.values[f"bridge.{inner_name}"] = inner_value
                else:
                    legacy(inner_name, inner_value, f"[bridge] {inner}")
        elif name == "animation" and isinstance(value, dict):
            own: dict[str, object] = {}
            for inner, body in value.items():
                inner_name = inner.replace("-", "_")
                if inner_name in layers and isinstance(body, dict):
                    table(f"animation.{inner_name}", body)
                elif inner_name == "agents" and isinstance(body, dict):
                    agent_tables(body)
                else:
                    own[inner] = body
            table("animation", own)
        elif name in SECTIONS and isinstance(value, dict):
            table(name, value)
        else:
            legacy(name, value, repr(key))
    return layer


def read_env(
    environ: Mapping[str, str], outputs: Mapping[str, type[object]] | None = None
) -> _Layer:
    """The settings in ``EMOMORPH_*`` variables.

    Variables under a section's prefix (``EMOMORPH_MQTT_``, ``EMOMORPH_OUTPUTS_``, …) must name a
    setting; other ``EMOMORPH_`` names are left alone, since other parts of emomorph read their
    own (``EMOMORPH_DATA``, ``EMOMORPH_FACE_CACHE``).

    Raises:
        ConfigError: an unknown variable under a section's prefix.
    """
    keys = _keys(registered_outputs() if outputs is None else outputs)
    by_env = {k.env: k for k in keys.values()}
    prefixes = tuple(f"{ENV_PREFIX}{s.upper()}_" for s in (*SECTIONS, "outputs"))
    layer = _Layer("environment")
    for var, value in environ.items():
        if not var.startswith(ENV_PREFIX) or var == CONFIG_ENV:
            continue
        key = by_env.get(var)
        old = var[len(ENV_PREFIX) :].lower()
        if key is not None:
            layer.values[key.dotted] = value
        elif old in LEGACY_KEYS:
            layer.add_legacy(old, value, var, _legacy_spelling(old, keys, lambda k: k.env))
        elif var.startswith(prefixes):
            raise ConfigError(f"environment {var}: unknown setting")
    return layer


def load_config(
    flags: Mapping[str, object] | None = None,
    *,
    config_file: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
    outputs: Mapping[str, type[object]] | None = None,
) -> BridgeConfig:
    """Merge defaults, the TOML file, the environment and flags (flags win).

    Args:
        flags: values by dotted key (``{"mqtt.broker_url": ...}``) from the command line or a
            caller; ``None`` values mean "not given". Old flat names are accepted with a
            :class:`ConfigDeprecationWarning`.
        config_file: a TOML file, or ``None`` (then ``EMOMORPH_CONFIG`` is used when set).
        environ: the environment (default ``os.environ``).
        outputs: output settings types by name (default: every registered output).

    Raises:
        ConfigError: naming the setting and where it came from.
    """
    registry = registered_outputs() if outputs is None else dict(outputs)
    keys = _keys(registry)
    env = os.environ if environ is None else environ
    layers: list[_Layer] = []
    path = config_file or env.get(CONFIG_ENV)
    if path:
        layers.append(read_toml(path, registry))
    layers.append(read_env(env, registry))
    given = _Layer("flags")
    for name, value in (flags or {}).items():
        if value is None:
            continue
        if _lookup(keys, name) is not None:
            given.values[name] = value
        elif name in LEGACY_KEYS:
            new = _legacy_spelling(name, keys, lambda k: repr(k.dotted))
            given.add_legacy(name, value, repr(name), new)
        else:
            raise ConfigError(f"unknown setting {name!r}")
    layers.append(given)

    grouped: dict[str, dict[str, object]] = {}
    for layer in layers:
        for dotted, value in layer.merged().items():
            key = _lookup(keys, dotted)
            assert key is not None  # every source keeps known keys only
            grouped.setdefault(key.section, {})[key.name] = _coerce(key, value, layer.source)
    sections = {name: _make(kind, grouped.get(name, {})) for name, kind in SECTIONS.items()}
    by_name = {
        name: _make(kind, grouped.get(f"outputs.{name}", {})) for name, kind in registry.items()
    }
    layer_settings = {
        name: _make_layer(kind, grouped.get(f"animation.{name}", {}), f"animation.{name}")
        for name, kind in registered_layers().items()
    }
    agents: dict[str, dict[str, Mapping[str, object]]] = {}
    for section, values in grouped.items():
        if section.startswith(f"{AGENTS_SECTION}."):
            agent, name = _agent_section(section)
            agents.setdefault(agent, {})[name] = values
    return _assemble(sections, by_name, layer_settings, agents)


def _assemble(
    sections: Mapping[str, object],
    outputs: Mapping[str, object],
    layers: Mapping[str, object],
    agents: Mapping[str, Mapping[str, Mapping[str, object]]],
) -> BridgeConfig:
    """A :class:`BridgeConfig` of section objects by name (their types checked here, once)."""
    for name, kind in SECTIONS.items():
        if type(sections[name]) is not kind:
            raise TypeError(f"section {name} must be {kind.__qualname__}")  # a bug, not input
    frozen = types.MappingProxyType
    return BridgeConfig(
        **sections,  # type: ignore[arg-type]  # checked just above
        outputs=OutputsConfig(frozen(dict(outputs))),
        layers=LayersConfig(
            frozen(dict(layers)),
            frozen(
                {
                    agent: frozen({name: frozen(dict(v)) for name, v in own.items()})
                    for agent, own in agents.items()
                }
            ),
        ),
    )


#: Default UDP ports of the avatar-engine outputs (VMC protocol; Live Link Face app).
VMC_PORT = 39539
LIVELINK_PORT = 11111


def parse_target(value: str, default_port: int, *, setting: str = "target") -> tuple[str, int]:
    """A UDP receiver: ``HOST``, ``HOST:PORT`` or ``[V6]:PORT`` as ``(host, port)``.

    Raises:
        ConfigError: the host is empty or the port is not 1..65535.
    """
    text = value.strip()
    host, port_text = text, ""
    if text.startswith("["):
        host, _, rest = text[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
    elif text.count(":") == 1:
        host, _, port_text = text.partition(":")
    if not host:
        raise ConfigError(f"{setting}: no host in {value!r}")
    if not port_text:
        return host, default_port
    if not port_text.isdigit() or not 1 <= int(port_text) <= 65535:
        raise ConfigError(f"{setting}: port must be 1..65535 in {value!r}")
    return host, int(port_text)


def check_agents(agents: tuple[str, ...], setting: str) -> None:
    """Every entry of an output's ``agents`` list is a valid agent id.

    Raises:
        ConfigError: naming the setting and the bad id.
    """
    for agent in agents:
        try:
            validate_id(agent)
        except SchemaError as exc:
            raise ConfigError(f"{setting}: {agent!r}: {exc}") from None


def check_profile(profile: str, setting: str) -> None:
    """``profile`` names a built-in rig profile.

    Raises:
        ConfigError: naming the setting and the profiles there are.
    """
    if profile not in PROFILES:
        raise ConfigError(f"{setting} must be one of {', '.join(PROFILES)}, got {profile!r}")
