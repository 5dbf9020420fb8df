"""The viewer's pure JavaScript (playout buffer, name matching, message handling) under Node's
own test runner (``node --test viewer/test/``); no browser and no npm packages needed."""

from __future__ import annotations

import shutil
import subprocess

from agent_bridge.pytest_plugin import require
from tests.conftest import ROOT


def test_viewer_unit_tests_pass_under_node() -> None:
    """Every viewer/test/*.test.js passes."""
    node = shutil.which("node")
    if node is None:
        require("node is not installed (apt-get install nodejs)")
    result = subprocess.run(
        [str(node), "--test", "viewer/test/"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    assert "# fail 0" in result.stdout
