"""Every setting of the bridge, from defaults, a TOML file, the environment and flags.

Precedence (later wins): built-in defaults < TOML file (``--config FILE.toml``, flat keys named as
the fields below) < environment (``EMOMORPH_`` + the field name in upper case, e.g.
``EMOMORPH_BROKER_URL``, ``EMOMORPH_FPS``) < command-line flags. :func:`load_config` does the
merge; :class:`BridgeConfig` is frozen and validated once, so the rest of the service never
re-checks a setting.
"""

from __future__ import annotations

import dataclasses
import os
import socket
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from urllib.parse import unquote, urlsplit

from agent_bridge.errors import ConfigError
from schemas import MAX_WAV_BYTES, PROFILES, validate_id
from schemas.errors import SchemaError

Role = Literal["all", "analyze", "animate"]
Protocol = Literal["5", "3.1.1"]
ROLES: tuple[str, ...] = ("all", "analyze", "animate")
#: Highest frame rate accepted (frames are sent whole to every viewer at this rate).
MAX_FPS = 120.0
#: Highest MJPEG frame rate accepted (each frame is a render and a JPEG encode on the CPU).
MAX_RENDER_FPS = 60.0
#: Largest side of an MJPEG frame (morph_gpu.mjpeg.MAX_STREAM_SIDE; a memory bound per size).
MAX_RENDER_SIDE = 1024
ENV_PREFIX = "EMOMORPH_"
#: The viewer shipped with the repository (``viewer/`` beside the packages).
DEFAULT_VIEWER_ROOT = Path(__file__).resolve().parents[1] / "viewer"


def _default_client_id() -> str:
    # Stable across restarts on one host, so the broker keeps this bridge's persistent session.
    host = "".join(c if c.isalnum() or c in "-_." else "-" for c in socket.gethostname())
    return f"emomorph-{host or 'bridge'}"[:64]


@dataclass(frozen=True)
class BridgeConfig:
    """All settings; see docs/BRIDGE.md for the table with defaults.

    Times are seconds, sizes bytes, rates frames per second.
    """

    # --- MQTT --------------------------------------------------------------------------------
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
    prefix: str = "eca"
    protocol: Protocol = "5"
    """MQTT protocol: ``5`` (default) or ``3.1.1`` (brokers such as amqtt)."""
    session_expiry_s: int = 3600
    """MQTT 5 session expiry: how long the broker keeps queued utterances while we are away
    (plain subscriptions; see ``shared_session_expiry_s`` for shared ones)."""
    shared_session_expiry_s: int = 0
    """MQTT 5 session expiry when audio comes through a shared subscription: a member that
    crashes stops taking a share this soon after the broker notices (0: at once; a broker such
    as Mosquitto keeps sending a disconnected member its share while its session lives, and
    drops those messages when the session expires)."""
    keepalive_s: int = 30
    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 30.0
    mqtt_queue: int = 10_000
    """Incoming messages held by the MQTT client before the bridge reads them."""
    role: Role = "all"
    """``all``, ``analyze`` (audio in, analysis out) or ``animate`` (analysis in, frames out)."""
    shared_subscription: bool | None = None
    """Take audio through ``$share/emomorph/...`` (MQTT 5 only) so N bridges split the work.
    Unset: by role, shared for ``analyze`` and not for ``all`` (a single bridge does not pay the
    price of scale-out; see docs/RELIABILITY.md)."""
    shutdown_drain_s: float = 5.0
    """With shared subscriptions, on SIGTERM: after unsubscribing, utterances already taken are
    finished for up to this long before the session ends (the rest get ``shutdown`` events)."""
    duplicate_window_s: float = 3600.0
    """An analysed utterance id is remembered this long; its audio arriving again within it (a
    QoS 1 redelivery after a reconnect or broker restart) is not analysed again."""
    duplicate_ids: int = 10_000
    """Utterance ids remembered at most for duplicate detection (the oldest is forgotten)."""

    # --- analysis ------------------------------------------------------------------------------
    workers: int = 0
    """Analysis processes; 0 means one per CPU core."""
    max_queue_per_agent: int = 8
    """Utterances of one agent waiting or in analysis; one more is rejected as ``overloaded``."""
    max_queue_total: int = 64
    analysis_timeout_s: float = 30.0
    max_wav_bytes: int = MAX_WAV_BYTES
    max_streams_per_agent: int = 4
    max_streams_total: int = 64
    stream_idle_s: float = 30.0
    """A stream with no chunk for this long is dropped with a ``timeout`` error."""
    adapt: bool = True
    """Per-agent speaker adaptation of the predictor."""

    # --- animation and viewers -----------------------------------------------------------------
    fps: float = 30.0
    start_delay_s: float = 0.1
    """Without a playback event, an utterance starts this long after its analysis is ready, so
    every bridge that animates the agent has the analysis before its first frame."""
    profile: str = "emotion"
    """Rig profile for viewers that do not ask for one."""
    http_host: str = "127.0.0.1"
    http_port: int = 8765
    token: str | None = None
    """When set, ``/ws`` and ``/audio`` need ``?token=`` (or ``Authorization: Bearer``)."""
    origins: tuple[str, ...] = ()
    """Allowed ``Origin`` headers for WebSockets; empty means this server's own origins
    (``http://127.0.0.1:PORT``, ``http://localhost:PORT``) and clients without one; ``*`` any."""
    max_viewers: int = 4000
    max_viewers_per_agent: int = 2000
    viewer_buffer_bytes: int = 64 * 1024
    """A viewer whose unsent bytes exceed this skips frames until it catches up (latest wins)."""
    sentence_queue: int = 16
    """Sentence messages held per viewer; the oldest is dropped when full."""
    ping_interval_s: float = 20.0
    ping_timeout_s: float = 20.0
    audio_cache_utterances: int = 8
    """Utterances per agent whose audio ``/audio/{agent}/{utterance}.wav`` can serve."""
    audio_cache_bytes: int = 64 << 20
    max_agents: int = 1000
    """Agents animated at once; past it the least recently active one without viewers is
    forgotten."""
    agent_idle_s: float = 600.0
    """An agent with no analysis and no viewer for this long is forgotten."""
    viewer_root: str = str(DEFAULT_VIEWER_ROOT)
    prebuild_face: bool = False
    """Build the default face for ``/models/face.glb`` at startup rather than on first request
    (it takes seconds of CPU; the demo turns this on)."""

    # --- server-side rendering (``GET /render/{agent}.mjpeg``) --------------------------------
    render: bool = False
    """Render the default face on the server and stream it as MJPEG (needs EGL; see
    docs/BRIDGE.md). Off: ``/render/...`` answers 404."""
    render_size: str = "320x320"
    """Frame size of the MJPEG stream, ``N`` or ``WxH``, each side 16..1024 pixels."""
    render_fps: float = 15.0
    """Frames per second of the MJPEG stream (each watched agent is rendered once per frame,
    whatever the number of clients)."""
    render_quality: int = 80
    """JPEG quality, 1..95."""
    render_antialias: str = "auto"
    """Antialiasing of the server-side render: ``auto`` (a post-process edge filter on a
    software rasteriser such as llvmpipe, where MSAA is shaded per sample on the CPU; MSAA on a
    GPU), ``msaa``, ``fxaa`` (the edge filter) or ``none``."""
    render_samples: int = 4
    """MSAA samples of the server-side render when it uses MSAA (0: none; on a software
    rasteriser 4x MSAA makes a frame of the default face 3 to 4 times dearer)."""
    render_max_clients: int = 16
    """MJPEG clients at once (all agents together); one more is answered 503."""

    # --- logging -------------------------------------------------------------------------------
    log_json: bool = False
    log_level: str = "INFO"

    def __post_init__(self) -> None:
        parse_broker_url(self.broker_url)
        if self.protocol not in ("5", "3.1.1"):
            raise ConfigError(f"protocol must be 5 or 3.1.1, got {self.protocol!r}")
        if self.role not in ROLES:
            raise ConfigError(f"role must be one of {', '.join(ROLES)}, got {self.role!r}")
        if not 1.0 <= self.fps <= MAX_FPS:
            raise ConfigError(f"fps must be in 1..{MAX_FPS:g}, got {self.fps}")
        if self.profile not in PROFILES:
            raise ConfigError(f"profile must be one of {', '.join(PROFILES)}")
        try:
            validate_id(self.client_id)
            for level in self.prefix.split("/"):
                validate_id(level)
        except SchemaError as exc:
            raise ConfigError(f"client_id/prefix: {exc}") from None
        if not 0 <= self.http_port < 65536:
            raise ConfigError(
                f"http port must be in 0..65535 (0: any free port), got {self.http_port}"
            )
        positive = (
            "max_queue_per_agent",
            "max_queue_total",
            "max_streams_per_agent",
            "max_streams_total",
            "max_viewers",
            "max_viewers_per_agent",
            "viewer_buffer_bytes",
            "sentence_queue",
            "audio_cache_utterances",
            "audio_cache_bytes",
            "max_wav_bytes",
            "session_expiry_s",
            "duplicate_ids",
            "keepalive_s",
            "mqtt_queue",
            "max_agents",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be positive")
        if not 0.0 <= self.start_delay_s <= 10.0:
            raise ConfigError("start_delay_s must be in 0..10")
        if self.workers < 0:
            raise ConfigError("workers must be >= 0 (0 = one per core)")
        for name in (
            "analysis_timeout_s",
            "stream_idle_s",
            "ping_interval_s",
            "ping_timeout_s",
            "reconnect_min_s",
            "reconnect_max_s",
            "agent_idle_s",
            "duplicate_window_s",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be positive")
        if self.shared_session_expiry_s < 0:
            raise ConfigError("shared_session_expiry_s must be >= 0")
        if not 0.0 <= self.shutdown_drain_s <= 600.0:
            raise ConfigError("shutdown_drain_s must be in 0..600")
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ConfigError("reconnect_max_s must be >= reconnect_min_s")
        _ = self.render_dimensions  # validates render_size
        if not 1.0 <= self.render_fps <= MAX_RENDER_FPS:
            raise ConfigError(f"render_fps must be in 1..{MAX_RENDER_FPS:g}, got {self.render_fps}")
        if not 1 <= self.render_quality <= 95:
            raise ConfigError(f"render_quality must be in 1..95, got {self.render_quality}")
        if self.render_antialias not in ("auto", "msaa", "fxaa", "none"):
            raise ConfigError(
                f"render_antialias must be auto, msaa, fxaa or none, got {self.render_antialias!r}"
            )
        if self.render_samples not in (0, 1, 2, 4, 8, 16):
            raise ConfigError(
                f"render_samples must be 0, 1, 2, 4, 8 or 16, got {self.render_samples}"
            )
        if self.render_max_clients <= 0:
            raise ConfigError("render_max_clients must be positive")

    @property
    def worker_count(self) -> int:
        """Analysis processes to start (``workers``, or the CPU count)."""
        return self.workers or max(1, os.cpu_count() or 1)

    @property
    def render_dimensions(self) -> tuple[int, int]:
        """``render_size`` as (width, height) in pixels.

        Raises:
            ConfigError: not ``N`` or ``WxH``, or a side outside 16..:data:`MAX_RENDER_SIDE`.
        """
        width, _, height = self.render_size.strip().lower().partition("x")
        if not width.isdigit() or not (height or width).isdigit():
            raise ConfigError(f"render_size must be N or WxH, got {self.render_size!r}")
        size = (int(width), int(height or width))
        if not all(16 <= side <= MAX_RENDER_SIDE for side in size):
            raise ConfigError(f"render_size sides must be in 16..{MAX_RENDER_SIDE}, got {size}")
        return size

    @property
    def broker(self) -> BrokerAddress:
        return parse_broker_url(self.broker_url)

    @property
    def use_shared_subscription(self) -> bool:
        """Whether audio is subscribed through ``$share/`` (asked for, or by role; MQTT 5)."""
        wanted = (
            self.role == "analyze" if self.shared_subscription is None else self.shared_subscription
        )
        return wanted and self.protocol == "5"

    @property
    def effective_session_expiry_s(self) -> int:
        """The session expiry sent on CONNECT: short when the audio is shared."""
        if self.use_shared_subscription:
            return self.shared_session_expiry_s
        return self.session_expiry_s

    def allowed_origins(self, port: int | None = None) -> list[str | None] | None:
        """Origins accepted on the WebSocket handshake (``None`` in the list: no Origin header,
        as non-browser clients send), or ``None`` for no check (``*``).

        Args:
            port: the bound HTTP port, when ``http_port`` is 0.
        """
        if "*" in self.origins:
            return None
        if self.origins:
            return [*self.origins, None]
        bound = port or self.http_port
        own = [f"http://{h}:{bound}" for h in ("127.0.0.1", "localhost", self.http_host)]
        return [*dict.fromkeys(own), None]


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


_FIELDS = {f.name: f for f in dataclasses.fields(BridgeConfig)}


def _bool(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("1", "true", "yes", "on"):
        return True
    if text in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"not a boolean: {value!r}")


def _number(value: Any, kind: type[int] | type[float]) -> int | float:
    if isinstance(value, bool):
        raise ValueError("not a number")  # noqa: TRY004 - reported as a bad setting, not a bug
    return kind(value)


def _strings(value: Any) -> tuple[str, ...]:
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    if isinstance(value, list | tuple) and all(isinstance(v, str) for v in value):
        return tuple(value)
    raise ValueError("expected a list of strings")


def _coerce(name: str, value: Any, source: str) -> Any:
    """Turn a value from TOML or the environment into the field's type."""
    kind = str(_FIELDS[name].type)
    try:
        if kind.startswith("bool"):
            return _bool(value)
        if kind.startswith("int"):
            return _number(value, int)
        if kind.startswith("float"):
            return _number(value, float)
        if kind.startswith("tuple"):
            return _strings(value)
    # TypeError: a TOML list or table for a number; OverflowError: inf or nan for an integer.
    except (ValueError, TypeError, OverflowError) as exc:
        raise ConfigError(f"{name} ({source}): {exc}") from None
    return None if value is None else str(value)


def _normalise(values: dict[str, Any]) -> dict[str, Any]:
    if "protocol" in values and values["protocol"] in ("4", "311", "v311", "3"):
        values["protocol"] = "3.1.1"
    if "protocol" in values and values["protocol"] in ("v5", "5.0"):
        values["protocol"] = "5"
    if "http" in values:
        values["http_host"], values["http_port"] = parse_host_port(str(values.pop("http")))
    return values


def read_toml(path: str | Path) -> dict[str, Any]:
    """Settings from a TOML file (flat keys; a ``[bridge]`` table is also accepted).

    Raises:
        ConfigError: unreadable, not TOML, or an unknown key.
    """
    try:
        data = tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"config file {path}: {exc}") from None
    if isinstance(data.get("bridge"), dict):
        data = {**{k: v for k, v in data.items() if k != "bridge"}, **data["bridge"]}
    out: dict[str, Any] = {}
    for key, value in data.items():
        name = key.replace("-", "_")
        if name == "http":
            out["http"] = value
            continue
        if name not in _FIELDS:
            raise ConfigError(f"config file {path}: unknown setting {key!r}")
        out[name] = _coerce(name, value, f"file {path}")
    return out


def read_env(environ: Mapping[str, str]) -> dict[str, Any]:
    """Settings from ``EMOMORPH_*`` variables (unknown ``EMOMORPH_`` names are ignored, since
    other parts of emomorph read their own, e.g. ``EMOMORPH_DATA``)."""
    out: dict[str, Any] = {}
    for key, value in environ.items():
        if not key.startswith(ENV_PREFIX):
            continue
        name = key[len(ENV_PREFIX) :].lower()
        if name == "http":
            out["http"] = value
        elif name == "broker":
            out["broker_url"] = value
        elif name in _FIELDS and name != "config":
            out[name] = _coerce(name, value, f"environment {key}")
    return out


def load_config(
    flags: Mapping[str, Any] | None = None,
    *,
    config_file: str | Path | None = None,
    environ: Mapping[str, str] | None = None,
) -> BridgeConfig:
    """Merge defaults, the TOML file, the environment and flags (flags win).

    Args:
        flags: values from the command line; ``None`` values mean "not given".
        config_file: a TOML file, or ``None`` (then ``EMOMORPH_CONFIG`` is used when set).
        environ: the environment (default ``os.environ``).

    Raises:
        ConfigError: naming the setting and where it came from.
    """
    env = os.environ if environ is None else environ
    merged: dict[str, Any] = {}
    path = config_file or env.get(f"{ENV_PREFIX}CONFIG")
    if path:
        merged.update(_normalise(read_toml(path)))
    merged.update(_normalise(read_env(env)))
    given = {k: v for k, v in (flags or {}).items() if v is not None}
    merged.update(_normalise(given))
    unknown = set(merged) - set(_FIELDS)
    if unknown:
        raise ConfigError(f"unknown settings: {', '.join(sorted(unknown))}")
    try:
        return BridgeConfig(**merged)
    except TypeError as exc:
        raise ConfigError(str(exc)) from None
