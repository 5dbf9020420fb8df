"""Package boundaries of DESIGN.md, checked on the source: who may import whom."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from tests.conftest import ROOT

OURS = {"schemas", "predictor", "morph_gpu", "agent_bridge"}


def imports_of(path: Path) -> set[str]:
    """Top-level module names and full dotted names imported by one file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                names.add(alias.name)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def package_imports(package: str) -> dict[Path, set[str]]:
    return {p: imports_of(p) for p in sorted((ROOT / package).rglob("*.py"))}


def test_schemas_is_standard_library_only() -> None:
    """schemas imports only the standard library and itself."""
    allowed = set(sys.stdlib_module_names) | {"schemas"}
    for path, names in package_imports("schemas").items():
        foreign = {n for n in names if n.split(".")[0] not in allowed}
        assert not foreign, f"{path.relative_to(ROOT)} imports {foreign}"


@pytest.mark.parametrize("package", ["predictor", "morph_gpu"])
def test_libraries_do_not_import_the_service(package: str) -> None:
    """predictor and morph_gpu never import agent_bridge (nor each other)."""
    forbidden = {"agent_bridge"} | ({"morph_gpu"} if package == "predictor" else {"predictor"})
    for path, names in package_imports(package).items():
        bad = {n for n in names if n.split(".")[0] in forbidden}
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_animation_engine_is_pure() -> None:
    """agent_bridge.animation has no asyncio, network clients or clock."""
    forbidden = {
        "asyncio",
        "websockets",
        "aiomqtt",
        "time",
        "socket",
        "threading",
        "datetime",
        "multiprocessing",
        "concurrent",
    }
    files = package_imports("agent_bridge/animation")
    assert files, "the animation package has no modules"
    for path, names in files.items():
        bad = {n for n in names if n.split(".")[0] in forbidden}
        assert not bad, f"{path.relative_to(ROOT)} imports {bad}"


def test_no_pickle_anywhere() -> None:
    """No module of ours imports pickle, joblib, dill or cloudpickle, or loads with pickle."""
    forbidden = {"pickle", "joblib", "dill", "cloudpickle", "shelve", "marshal"}
    for package in OURS:
        for path in (ROOT / package).rglob("*.py"):
            names = imports_of(path)
            bad = {n for n in names if n.split(".")[0] in forbidden}
            assert not bad, f"{path.relative_to(ROOT)} imports {bad}"
            assert "allow_pickle=True" not in path.read_text(), path
