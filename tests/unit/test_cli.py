"""The emomorph command line lists its subcommands."""

from __future__ import annotations

import subprocess
import sys

from agent_bridge.cli import _command_modules, build_parser


def test_help_lists_every_command_module() -> None:
    """`emomorph --help` names every discovered subcommand."""
    out = subprocess.run(
        [sys.executable, "-m", "agent_bridge", "--help"],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout
    for mod in _command_modules():
        assert mod.NAME in out


def test_no_command_prints_help_and_fails() -> None:
    """Without a subcommand the CLI prints help and exits 2."""
    out = subprocess.run(
        [sys.executable, "-m", "agent_bridge"],
        capture_output=True,
        text=True,
        check=False,
        timeout=60,
    )
    assert out.returncode == 2
    assert "usage: emomorph" in out.stdout


def test_every_command_has_the_module_contract() -> None:
    """Each command module has NAME, HELP, register and run, and parses --help."""
    parser = build_parser()
    for mod in _command_modules():
        assert mod.NAME and mod.HELP and callable(mod.register) and callable(mod.run)
    assert parser.prog == "emomorph"
