"""``emomorph serve``: the bridge against a real broker."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

NAME = "serve"
HELP = "run the bridge: MQTT utterances in, emotion out, weight frames to WebSocket viewers"
ORDER = 20


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags shared by ``serve`` and ``demo``. Every setting also has a TOML key and an
    ``EMOMORPH_*`` variable, and ``--set SECTION.KEY=VALUE`` reaches any of them (flags win)."""
    parser.add_argument("--config", metavar="FILE.toml", help="settings file (TOML)")
    parser.add_argument(
        "--set",
        action="append",
        dest="settings",
        metavar="SECTION.KEY=VALUE",
        help="any setting, e.g. --set outputs.render.quality=70 (repeatable; docs/BRIDGE.md)",
    )
    parser.add_argument(
        "--http", metavar="HOST:PORT", help="HTTP + WebSocket address (default 127.0.0.1:8765)"
    )
    parser.add_argument("--fps", type=float, help="frame rate, 1..120 (default 30)")
    parser.add_argument(
        "--profile",
        choices=("emotion", "arkit", "vrm"),
        help="rig profile for viewers that do not ask (default emotion)",
    )
    parser.add_argument("--workers", type=int, help="analysis processes (default: one per core)")
    parser.add_argument("--token", help="require ?token= on /ws and /audio")
    parser.add_argument(
        "--origin",
        action="append",
        dest="origins",
        metavar="ORIGIN",
        help="allowed WebSocket Origin (repeatable; '*' for any)",
    )
    parser.add_argument(
        "--render",
        action="store_true",
        default=None,
        help="serve GET /render/{agent}.mjpeg, the face rendered on the server (needs EGL)",
    )
    parser.add_argument("--render-size", metavar="N|WxH", help="MJPEG frame size (default 320)")
    parser.add_argument("--render-fps", type=float, help="MJPEG frame rate, 1..60 (default 15)")
    parser.add_argument(
        "--vmc",
        action="append",
        metavar="HOST[:PORT]",
        help="send VMC (OSC) bundles to a receiver, port 39539 by default (repeatable)",
    )
    parser.add_argument(
        "--livelink",
        action="append",
        metavar="HOST[:PORT]",
        help="send Live Link Face packets to Unreal, port 11111 by default (repeatable)",
    )
    parser.add_argument(
        "--mqtt-frames",
        action="store_true",
        default=None,
        help="publish frames on {prefix}/{agent}/frames with a retained {prefix}/{agent}/rig",
    )
    parser.add_argument(
        "--log-json", action="store_true", default=None, help="one JSON object per log line"
    )
    parser.add_argument("--log-level", help="DEBUG, INFO (default), WARNING")


def register(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--broker",
        metavar="URL",
        help="mqtt://HOST:PORT or mqtts://HOST:PORT (default mqtt://127.0.0.1:1883)",
    )
    parser.add_argument(
        "--role",
        choices=("all", "analyze", "animate"),
        help="all (default), analyze (audio in, analysis out) or animate (analysis in, frames out)",
    )
    parser.add_argument("--client-id", help="stable MQTT client id (persistent session key)")
    parser.add_argument("--prefix", help="topic prefix (default eca)")
    parser.add_argument("--protocol", choices=("5", "3.1.1"), help="MQTT protocol (default 5)")
    parser.add_argument("--username", help="broker user name")
    parser.add_argument("--password", help="broker password (prefer EMOMORPH_MQTT_PASSWORD)")
    parser.add_argument("--ca-file", help="CA bundle for mqtts://")
    parser.add_argument("--cert-file", help="client certificate for mqtts://")
    parser.add_argument("--key-file", help="client key for mqtts://")
    add_bridge_arguments(parser)


#: Flags (argparse ``dest``) and the setting each sets.
FLAG_KEYS: dict[str, str] = {
    "broker": "mqtt.broker_url",
    "role": "bridge.role",
    "client_id": "mqtt.client_id",
    "prefix": "mqtt.prefix",
    "protocol": "mqtt.protocol",
    "username": "mqtt.username",
    "password": "mqtt.password",
    "ca_file": "mqtt.ca_file",
    "cert_file": "mqtt.cert_file",
    "key_file": "mqtt.key_file",
    "fps": "animation.fps",
    "profile": "animation.profile",
    "workers": "analysis.workers",
    "token": "http.token",
    "render": "outputs.render.enabled",
    "render_size": "outputs.render.size",
    "render_fps": "outputs.render.fps",
    "mqtt_frames": "outputs.mqtt.enabled",
    "log_json": "log.json",
    "log_level": "log.level",
}


def flags_from(args: argparse.Namespace) -> dict[str, object]:
    """The settings given on the command line, by dotted key (``None`` = not given).

    Raises:
        ConfigError: ``--http`` is not HOST:PORT, or a ``--set`` is not KEY=VALUE.
    """
    from agent_bridge.config import parse_host_port
    from agent_bridge.errors import ConfigError

    flags: dict[str, object] = {}
    for item in getattr(args, "settings", None) or ():
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set {item!r}: expected SECTION.KEY=VALUE")
        flags[key.strip()] = value
    # A flag of its own wins over --set of the same key.
    for dest, key in FLAG_KEYS.items():
        if getattr(args, dest, None) is not None:
            flags[key] = getattr(args, dest)
    http = getattr(args, "http", None)
    if http is not None:
        flags["http.host"], flags["http.port"] = parse_host_port(http)
    origins = getattr(args, "origins", None)
    if origins:
        flags["http.origins"] = tuple(origins)
    for name in ("vmc", "livelink"):
        targets = getattr(args, name, None)
        if targets:
            flags[f"outputs.{name}.targets"] = tuple(targets)
    return flags


def reporting_render_unavailable(main: Callable[[], int], prog: str) -> int:
    """``main()``; when ``--render`` finds no EGL at startup, one line on stderr and status 1
    (the message names the packages to install), not a traceback."""
    from morph_gpu.errors import RenderUnavailable

    failure = None
    try:
        return main()
    except* RenderUnavailable as group:
        failure = group.exceptions[0]
    sys.stderr.write(f"{prog}: --render: {failure}\n")
    return 1


def run(args: argparse.Namespace) -> int:
    from agent_bridge.config import load_config
    from agent_bridge.errors import ConfigError
    from agent_bridge.shell.runner import run_bridge

    try:
        config = load_config(flags_from(args), config_file=args.config)
    except ConfigError as exc:
        sys.stderr.write(f"emomorph serve: {exc}\n")
        return 2
    return reporting_render_unavailable(lambda: run_bridge(config), "emomorph serve")
