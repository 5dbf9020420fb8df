"""The default face's GLB, built once per machine and kept in the user's cache directory.

Building the face (:func:`morph_gpu.face.build_face`) is seconds of numpy, paid by every process
that serves or renders it. Its bytes depend only on the generator's code and on the numeric
libraries, so they are cached under a key that hashes exactly those: the source of
``morph_gpu/face.py``, ``model.py`` and ``gltf.py`` (the writer), the numpy and pygltflib
versions, the Python version and the machine type. Any edit to the generator is a new key, so a
stale face is never served.

Where: ``$XDG_CACHE_HOME/emomorph/`` (default ``~/.cache/emomorph/``), file
``face-<key>.glb``. Writes go to a temporary file in that directory, then ``os.replace`` (atomic
on POSIX): concurrent processes each write a whole file and one wins; a reader never sees half a
file. A file whose GLB header does not match its length is rebuilt. Older ``face-*.glb`` files
are removed when a new one is written, so the directory holds one face. When the directory
cannot be created or written (read-only home, no home), the face is built in memory, used as is.
``EMOMORPH_FACE_CACHE=0`` turns the cache off (the build is then timed by ``bench render``).
"""

from __future__ import annotations

import contextlib
import hashlib
import logging
import os
import platform
import sys
import tempfile
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import numpy as np

log = logging.getLogger("emomorph.face")

#: Bumped when the cache layout changes.
CACHE_FORMAT = 1
#: The modules whose source decides the face's bytes.
_SOURCES = ("face.py", "model.py", "gltf.py")


def cache_key() -> str:
    """Hex digest of everything the default face's bytes depend on (see the module docstring)."""
    digest = hashlib.sha256(f"emomorph-face-{CACHE_FORMAT}".encode())
    here = Path(__file__).resolve().parent
    for name in _SOURCES:
        digest.update(name.encode() + b"\0" + (here / name).read_bytes() + b"\0")
    try:
        pygltflib = metadata.version("pygltflib")
    except metadata.PackageNotFoundError:
        pygltflib = "?"
    versions = (np.__version__, pygltflib, sys.version.split()[0], platform.machine())
    digest.update("\0".join(versions).encode())
    return digest.hexdigest()[:32]


def cache_dir() -> Path | None:
    """``$XDG_CACHE_HOME/emomorph`` or ``~/.cache/emomorph``; ``None`` when turned off or no
    home directory is known."""
    if os.environ.get("EMOMORPH_FACE_CACHE", "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    base = os.environ.get("XDG_CACHE_HOME", "").strip()
    if base and Path(base).is_absolute():  # the XDG spec: a relative value is to be ignored
        return Path(base) / "emomorph"
    try:
        return Path.home() / ".cache" / "emomorph"
    except RuntimeError:  # no home directory can be determined
        return None


def _whole_glb(data: bytes) -> bool:
    # The GLB header (glTF 2.0 section 4.4.2): magic, version 2, and the total length, which
    # catches a truncated file; anything subtler fails the full parse in default_face().
    return (
        len(data) >= 12
        and data[:4] == b"glTF"
        and int.from_bytes(data[4:8], "little") == 2
        and int.from_bytes(data[8:12], "little") == len(data)
    )


def cached_glb(build: Callable[[], bytes], directory: Path | None = None) -> bytes:
    """The GLB from the cache, or ``build()`` (then written to the cache when possible).

    Args:
        build: makes the GLB bytes (seconds).
        directory: the cache directory (default :func:`cache_dir`; ``None`` there: no cache).
    """
    folder = directory if directory is not None else cache_dir()
    if folder is None:
        return build()
    path = folder / f"face-{cache_key()}.glb"
    with contextlib.suppress(OSError):
        data = path.read_bytes()
        if _whole_glb(data):
            return data
        log.warning("cached face %s is damaged; rebuilding it", path)
    data = build()
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=".face-", suffix=".tmp", dir=folder)
        try:
            with os.fdopen(fd, "wb") as out:
                out.write(data)
            os.replace(tmp, path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        for old in folder.glob("face-*.glb"):
            if old != path:
                with contextlib.suppress(OSError):
                    old.unlink()
    except OSError as exc:
        log.info("face cache not written (%s); using the face built in memory", exc)
    return data
