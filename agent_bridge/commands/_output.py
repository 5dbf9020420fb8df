"""Terminal output shared by the subcommands (a private module: not a command itself)."""

from __future__ import annotations

import sys


def say(text: str, err: bool = False) -> None:
    """One line to stdout (or stderr), flushed so piped JSON lines arrive as they are made."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + "\n")
    stream.flush()
