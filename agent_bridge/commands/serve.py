"""``emomorph serve``: the bridge against a real broker."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from typing import Any

NAME = "serve"
HELP = "run the bridge: MQTT utterances in, emotion out, weight frames to WebSocket viewers"
ORDER = 20


def add_bridge_arguments(parser: argparse.ArgumentParser) -> None:
    """Flags shared by ``serve`` and ``demo``; every flag also has a TOML key and an
    ``EMOMORPH_*`` variable (flags win)."""
    parser.add_argument("--config", metavar="FILE.toml", help="settings file (TOML)")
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
    parser.add_argument("--password", help="broker password (prefer EMOMORPH_PASSWORD)")
    parser.add_argument("--ca-file", help="CA bundle for mqtts://")
    parser.add_argument("--cert-file", help="client certificate for mqtts://")
    parser.add_argument("--key-file", help="client key for mqtts://")
    add_bridge_arguments(parser)


def flags_from(args: argparse.Namespace) -> dict[str, Any]:
    """The settings given on the command line (``None`` = not given)."""
    names = (
        "role",
        "client_id",
        "prefix",
        "protocol",
        "username",
        "password",
        "ca_file",
        "cert_file",
        "key_file",
        "http",
        "fps",
        "profile",
        "workers",
        "token",
        "render",
        "render_size",
        "render_fps",
        "mqtt_frames",
        "log_json",
        "log_level",
    )
    flags = {n: getattr(args, n, None) for n in names}
    flags["broker_url"] = getattr(args, "broker", None)
    origins = getattr(args, "origins", None)
    flags["origins"] = tuple(origins) if origins else None
    for name in ("vmc", "livelink"):
        targets = getattr(args, name, None)
        flags[name] = tuple(targets) if targets else None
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
