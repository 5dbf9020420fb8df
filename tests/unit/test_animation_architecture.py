"""The animation package stays a pure core: no event loop, network or clock imports."""

from __future__ import annotations

import ast
from pathlib import Path

import agent_bridge.animation

PACKAGE = Path(agent_bridge.animation.__file__).parent
#: Modules that would bring a clock, an event loop or the network into the engine.
FORBIDDEN = {
    "asyncio",
    "websockets",
    "aiomqtt",
    "amqtt",
    "paho",
    "time",
    "socket",
    "threading",
    "datetime",
    "random",
    "selectors",
}


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_animation_imports_no_clock_loop_or_network() -> None:
    """No module of agent_bridge.animation imports asyncio, websockets, aiomqtt, time or kin."""
    sources = sorted(PACKAGE.rglob("*.py"))
    assert len(sources) >= 6
    for path in sources:
        roots = {name.split(".")[0] for name in imported_modules(path)}
        assert not roots & FORBIDDEN, f"{path.name} imports {sorted(roots & FORBIDDEN)}"
