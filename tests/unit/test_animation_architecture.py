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


#: The engine core also does no file I/O (profiles.py reads profile files, plot.py writes figures).
CORE = ("engine.py", "channels.py", "mouth.py", "rig.py", "errors.py")
IO_MODULES = {"os", "pathlib", "io", "json", "importlib", "shutil", "tempfile", "subprocess"}


def test_engine_core_does_no_io() -> None:
    """engine, channels, mouth, rig and errors import nothing that reads or writes files."""
    for name in CORE:
        roots = {module.split(".")[0] for module in imported_modules(PACKAGE / name)}
        assert not roots & IO_MODULES, f"{name} imports {sorted(roots & IO_MODULES)}"


def test_animation_imports_no_clock_loop_or_network() -> None:
    """No module of agent_bridge.animation imports asyncio, websockets, aiomqtt, time or kin."""
    sources = sorted(PACKAGE.rglob("*.py"))
    assert len(sources) >= 6
    for path in sources:
        roots = {name.split(".")[0] for name in imported_modules(path)}
        assert not roots & FORBIDDEN, f"{path.name} imports {sorted(roots & FORBIDDEN)}"
