"""``emomorph demo``: embedded broker, the bridge, the viewer and sample speech."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from agent_bridge.commands.serve import (
    add_bridge_arguments,
    flags_from,
    reporting_render_unavailable,
)

NAME = "demo"
HELP = "run everything on this machine: broker, bridge, viewer at http://127.0.0.1:8765/"
ORDER = 10


def register(parser: argparse.ArgumentParser) -> None:
    add_bridge_arguments(parser)
    parser.add_argument(
        "--no-samples", action="store_true", help="do not publish the sample utterances"
    )


def run(args: argparse.Namespace) -> int:
    from agent_bridge.config import load_config
    from agent_bridge.errors import ConfigError
    from agent_bridge.logs import setup_logging
    from agent_bridge.shell.demo import run_demo
    from agent_bridge.shell.runner import leave_when_threads_end, run_reporting_os_errors

    try:
        config = load_config(flags_from(args), config_file=args.config)
    except ConfigError as exc:
        sys.stderr.write(f"emomorph demo: {exc}\n")
        return 2
    setup_logging(json_lines=config.log.json, level=config.log.level)
    status = reporting_broker_missing(
        lambda: reporting_render_unavailable(
            lambda: run_reporting_os_errors(
                run_demo(config, loop_clips=not args.no_samples), "emomorph demo"
            ),
            "emomorph demo",
        )
    )
    leave_when_threads_end(status)
    return status


def reporting_broker_missing(main: Callable[[], int]) -> int:
    """``main()``; when ``mosquitto`` is not installed, one line on stderr saying how to get it
    (or how to go without it) and status 1, not a traceback."""
    from agent_bridge.shell.mosquitto import ComponentMissingError

    failure = None
    try:
        return main()
    except* ComponentMissingError as group:
        failure = group.exceptions[0]
    sys.stderr.write(
        f"emomorph demo: the demo starts its own Mosquitto broker, but {failure}. "
        "Or run a broker yourself and use: emomorph serve --broker mqtt://HOST:PORT\n"
    )
    return 1
