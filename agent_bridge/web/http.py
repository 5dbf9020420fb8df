"""The HTTP side of the bridge's one port: routing, static files, JSON replies.

Served next to the WebSocket endpoint by websockets' ``process_request`` hook (one port, no extra
dependency). Routes::

    GET /                           viewer/index.html
    GET /<file>                     a file under viewer/ (not node_modules, not dot-files)
    GET /node_modules/three/<file>  three.js from viewer/node_modules (the viewer's import map),
                                    with its decoders (Draco, Basis/KTX2, meshopt) under
                                    examples/jsm/libs/
    GET /node_modules/@pixiv/three-vrm/<file>  the VRM loader (VENDOR_PACKAGES)
    GET /node_modules/mqtt/dist/<file>  mqtt.js's browser build (the viewer's ``?mqtt=`` mode)
    GET /models/face.glb            the default face (morph_gpu.default_face_glb())
    GET /healthz                    JSON status
    GET /agents                     JSON list of active agents
    GET /audio/{agent}/{utt}.wav    recent utterance audio (token-protected when a token is set)
    GET /ws/{agent}?profile=&token= the WebSocket (upgrade), see ws_out
    GET /render/{agent}.mjpeg       the face rendered on the server, multipart JPEG (render_out;
                                    streamed by the front in front of websockets, not here)

Static files are resolved by :func:`resolve_static`, which refuses ``..``, ``.`` and hidden
segments after percent-decoding, backslashes and NULs, and anything whose real path (symlinks
followed) is not inside the root.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, unquote, urlsplit

#: MIME types by suffix; JavaScript as text/javascript (RFC 9239), glTF binary as registered
#: with IANA (model/gltf-binary).
MIME_TYPES: dict[str, str] = {
    ".html": "text/html; charset=utf-8",
    ".htm": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".mjs": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".json": "application/json",
    ".map": "application/json",
    ".glb": "model/gltf-binary",
    ".gltf": "model/gltf+json",
    ".vrm": "model/gltf-binary",
    ".bin": "application/octet-stream",
    ".webp": "image/webp",
    ".png": "image/png",
    ".jpg": "image/jpeg",
    ".jpeg": "image/jpeg",
    ".svg": "image/svg+xml",
    ".ico": "image/x-icon",
    ".wasm": "application/wasm",
    ".wav": "audio/wav",
    ".txt": "text/plain; charset=utf-8",
    ".md": "text/markdown; charset=utf-8",
    ".ktx2": "image/ktx2",
}
#: npm packages the viewer imports, served from viewer/node_modules/ (pinned in
#: viewer/package-lock.json); nothing else under node_modules is reachable.
VENDOR_PACKAGES: tuple[str, ...] = ("three", "@pixiv/three-vrm", "mqtt/dist")
#: Longest request path considered (a security limit; real paths are far shorter).
MAX_PATH_CHARS = 2048
#: Path prefix of the MJPEG streams (``/render/{agent}.mjpeg``).
RENDER_PREFIX = "/render/"
#: Largest static file served (the viewer's files are a few MB at most).
MAX_STATIC_BYTES = 32 << 20


@dataclass(frozen=True)
class Reply:
    """An HTTP response before it is handed to websockets."""

    status: int
    body: bytes = b""
    content_type: str = "text/plain; charset=utf-8"
    headers: dict[str, str] = field(default_factory=dict)


def text_reply(status: int, text: str) -> Reply:
    return Reply(status, text.encode() + b"\n")


def json_reply(obj: Any, status: int = 200) -> Reply:
    return Reply(
        status,
        json.dumps(obj, separators=(",", ":")).encode(),
        "application/json",
        {"Cache-Control": "no-store"},
    )


def content_type(path: Path) -> str:
    """The Content-Type for a file name (``application/octet-stream`` when unknown)."""
    return MIME_TYPES.get(path.suffix.lower(), "application/octet-stream")


def split_target(target: str) -> tuple[str, dict[str, str]]:
    """Request target to (path, first value of each query parameter). The path stays
    percent-encoded; :func:`resolve_static` decodes it."""
    parts = urlsplit(target)
    query = {k: v[0] for k, v in parse_qs(parts.query, max_num_fields=20).items()}
    return parts.path or "/", query


def resolve_static(root: Path, url_path: str) -> Path | None:
    """Map a URL path onto a regular file inside ``root``, or ``None``.

    ``url_path`` is percent-decoded once; a segment that is empty is skipped, and ``.``, ``..``,
    a segment starting with a dot, a backslash or NUL anywhere refuse the request. The file's
    real path (after symlinks) must lie inside the real root.
    """
    if len(url_path) > MAX_PATH_CHARS:
        return None
    try:
        decoded = unquote(url_path, errors="strict") if "%" in url_path else url_path
    except UnicodeDecodeError:
        return None
    if "\\" in decoded or "\x00" in decoded:
        return None
    segments = [s for s in decoded.split("/") if s]
    if any(s in (".", "..") or s.startswith(".") for s in segments):
        return None
    real_root = root.resolve()
    candidate = real_root.joinpath(*segments) if segments else real_root
    if candidate.is_dir():
        candidate = candidate / "index.html"
    try:
        real = candidate.resolve(strict=True)
    except (OSError, RuntimeError):
        return None
    if not real.is_relative_to(real_root) or not real.is_file():
        return None
    return real


def etag_for(data: bytes) -> str:
    return '"' + hashlib.blake2b(data, digest_size=12).hexdigest() + '"'


def static_reply(path: Path, *, if_none_match: str | None, immutable: bool) -> Reply:
    """A file's reply with cache headers: an ETag on every file, ``no-cache`` (revalidate) for
    the viewer's own files, a day of caching for pinned third-party modules (``immutable``)."""
    try:
        size = path.stat().st_size
        if size > MAX_STATIC_BYTES:
            return text_reply(413, "file too large to serve")
        data = path.read_bytes()
    except OSError:
        return text_reply(404, "not found")
    return bytes_reply(
        data,
        content_type(path),
        if_none_match=if_none_match,
        cache="public, max-age=86400" if immutable else "no-cache",
    )


def bytes_reply(data: bytes, ctype: str, *, if_none_match: str | None, cache: str) -> Reply:
    """``data`` with an ETag; ``304 Not Modified`` when the client already has it."""
    tag = etag_for(data)
    headers = {"ETag": tag, "Cache-Control": cache, "X-Content-Type-Options": "nosniff"}
    if if_none_match is not None and tag in [t.strip() for t in if_none_match.split(",")]:
        return Reply(304, b"", ctype, headers)
    return Reply(200, data, ctype, headers)


@dataclass(frozen=True)
class Route:
    """What a request path asks for."""

    kind: str  # static, three (a vendor package: three, three-vrm, mqtt.js), face, healthz, …
    agent: str | None = None
    utterance: str | None = None
    rest: str = ""
    #: for ``three``: which of :data:`VENDOR_PACKAGES` (its folder under node_modules).
    package: str = "three"


def route(path: str) -> Route:
    """Classify a (still percent-encoded) request path."""
    if path == "/healthz":
        return Route("healthz")
    if path == "/agents":
        return Route("agents")
    if path == "/models/face.glb":
        return Route("face")
    if path.startswith("/ws/"):
        agent = unquote(path[len("/ws/") :])
        return Route("ws", agent=agent)
    if path.startswith(RENDER_PREFIX):
        name = path[len(RENDER_PREFIX) :]
        if not name.endswith(".mjpeg") or "/" in name:
            return Route("not_found")
        return Route("render", agent=unquote(name[: -len(".mjpeg")]))
    if path.startswith("/audio/"):
        tail = path[len("/audio/") :]
        agent, sep, name = tail.partition("/")
        if not sep or not name.endswith(".wav"):
            return Route("not_found")
        return Route("audio", agent=unquote(agent), utterance=unquote(name[: -len(".wav")]))
    if path.startswith("/node_modules/"):
        rest = path[len("/node_modules/") :]
        for package in VENDOR_PACKAGES:
            if rest.startswith(package + "/"):
                return Route("three", rest=rest[len(package) + 1 :], package=package)
        return Route("not_found")
    return Route("static", rest=path)
