"""The default face passes the Khronos glTF-Validator (npm gltf-validator via node)."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from agent_bridge.pytest_plugin import require
from morph_gpu import default_face_glb

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = Path(__file__).with_name("validate_gltf.mjs")


def test_default_face_has_no_validator_errors(tmp_path: Path) -> None:
    """validateBytes reports 0 errors and 0 warnings for the written face."""
    node = shutil.which("node")
    if node is None or not (ROOT / "viewer" / "node_modules" / "gltf-validator").exists():
        require("node or viewer/node_modules/gltf-validator missing (run: cd viewer && npm ci)")
    path = tmp_path / "face.glb"
    path.write_bytes(default_face_glb())
    done = subprocess.run(
        [node, str(SCRIPT), str(path)], capture_output=True, check=True, timeout=120
    )
    issues = json.loads(done.stdout)["issues"]
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, errors[:5]
    assert issues["numWarnings"] == 0, issues["messages"][:5]
