"""Terminal output shared by the subcommands (a private module: not a command itself)."""

from __future__ import annotations

import json
import sys
from collections.abc import Callable
from pathlib import Path


def say(text: str, err: bool = False) -> None:
    """One line to stdout (or stderr), flushed so piped JSON lines arrive as they are made."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + "\n")
    stream.flush()


def plot_path(out: str, index: int, count: int) -> Path:
    """Where ``--plot OUT`` draws file ``index`` of ``count``: OUT itself for a single file."""
    path = Path(out)
    if count == 1:
        return path
    return path.with_name(f"{path.stem}-{index + 1}{path.suffix or '.png'}")


def file_failed(path: str, exc: Exception, *, as_json: bool) -> None:
    """Report a file that could not be read or analysed: a JSON line ``{"file", "error": {code,
    message}}`` with ``--json``, else a line on stderr. An ``OSError`` is ``bad_audio``; a
    predictor error carries its own code."""
    if isinstance(exc, OSError):
        code, message = "bad_audio", f"{path}: {exc.strerror}"
    else:
        code, message = str(getattr(exc, "code", "internal")), str(exc)
    if as_json:
        say(json.dumps({"file": path, "error": {"code": code, "message": message}}))
    else:
        say(f"{path}: error ({code}): {message}", err=True)


def write_plot(draw: Callable[[Path], object], out: Path, path: str) -> bool:
    """Draw one file's plot to ``out``; says where it went (or why not) on stderr."""
    try:
        draw(out)
    except OSError as exc:
        say(f"{path}: cannot write the plot {out}: {exc.strerror}", err=True)
        return False
    say(f"{path}: plot written to {out}", err=True)
    return True
