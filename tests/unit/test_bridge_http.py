"""HTTP routing and static file resolution: MIME types, cache headers, no way out of the root."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from agent_bridge.web.front import RequestHeadError, parse_request_head
from agent_bridge.web.http import (
    Route,
    bytes_reply,
    content_type,
    resolve_static,
    route,
    split_target,
)


@pytest.fixture
def root(tmp_path: Path) -> Path:
    """A viewer folder with an index, a module, a hidden file and a secret beside it."""
    viewer = tmp_path / "viewer"
    (viewer / "js").mkdir(parents=True)
    (viewer / "index.html").write_text("<!doctype html>")
    (viewer / "js" / "app.mjs").write_text("export {};")
    (viewer / ".env").write_text("secret")
    (tmp_path / "secret.txt").write_text("outside")
    os.symlink(tmp_path / "secret.txt", viewer / "link.txt")
    return viewer


def test_index_and_files(root: Path) -> None:
    """/ and directories serve index.html; files resolve inside the root."""
    assert resolve_static(root, "/") == (root / "index.html").resolve()
    assert resolve_static(root, "/js/app.mjs") == (root / "js" / "app.mjs").resolve()


@pytest.mark.parametrize(
    "path",
    [
        "/../secret.txt",
        "/js/../../secret.txt",
        "/%2e%2e/secret.txt",
        "/%2E%2E%2Fsecret.txt",
        "/js/%2e%2e/%2e%2e/secret.txt",
        "/..%5csecret.txt",
        "/.env",
        "/link.txt",
        "/index.html%00.png",
        "/%ff%fe",
        "/nope.html",
    ],
)
def test_traversal_attempts_are_refused(root: Path, path: str) -> None:
    """Dot segments (plain or encoded), backslashes, NULs, hidden files and symlinks out fail."""
    assert resolve_static(root, path) is None


def test_mime_types() -> None:
    """JavaScript modules are text/javascript; glb is model/gltf-binary; unknown is octet."""
    assert content_type(Path("a.mjs")).startswith("text/javascript")
    assert content_type(Path("a.js")).startswith("text/javascript")
    assert content_type(Path("a.glb")) == "model/gltf-binary"
    assert content_type(Path("a.html")).startswith("text/html")
    assert content_type(Path("a.bin")) == "application/octet-stream"


def test_etag_revalidation() -> None:
    """A matching If-None-Match gives 304 with no body; headers carry nosniff."""
    first = bytes_reply(b"abc", "text/plain", if_none_match=None, cache="no-cache")
    assert first.status == 200
    assert first.headers["X-Content-Type-Options"] == "nosniff"
    again = bytes_reply(b"abc", "text/plain", if_none_match=first.headers["ETag"], cache="no-cache")
    assert (again.status, again.body) == (304, b"")


def test_routes() -> None:
    """Paths map to their routes; query parameters are split off."""
    path, query = split_target("/ws/robot%201?profile=arkit&token=t")
    assert query == {"profile": "arkit", "token": "t"}
    assert route(path).kind == "ws"
    assert route(path).agent == "robot 1"
    audio = route("/audio/robot/u1.wav")
    assert (audio.kind, audio.agent, audio.utterance) == ("audio", "robot", "u1")
    assert route("/node_modules/three/build/three.module.js").rest == "build/three.module.js"
    assert route("/node_modules/other/x.js").kind == "not_found"
    vrm = route("/node_modules/@pixiv/three-vrm/lib/three-vrm.module.js")
    assert (vrm.kind, vrm.package, vrm.rest) == (
        "three",
        "@pixiv/three-vrm",
        "lib/three-vrm.module.js",
    )
    assert route("/node_modules/@pixiv/three-vrm-core/x.js").kind == "not_found"
    assert route("/node_modules/three-stdlib/x.js").kind == "not_found"
    assert route("/models/face.glb").kind == "face"
    assert route("/healthz").kind == "healthz"
    assert route("/agents").kind == "agents"
    assert route("/audio/robot").kind == "not_found"


def test_render_route() -> None:
    """/render/{agent}.mjpeg names the agent (percent-decoded); other shapes are not found."""
    assert route("/render/robot.mjpeg") == Route("render", agent="robot")
    assert route("/render/r%C3%B6bot.mjpeg").agent == "röbot"
    assert route("/render/robot.jpg").kind == "not_found"
    assert route("/render/a/b.mjpeg").kind == "not_found"


def test_request_head_parser_limits() -> None:
    """The front parses a streaming route's head with websockets' rules: GET only, HTTP/1.1,
    a bounded number of headers; anything else is a RequestHeadError (a 400)."""
    ok = parse_request_head(b"GET /render/a.mjpeg?token=t HTTP/1.1\r\nHost: x\r\nOrigin: o\r\n\r\n")
    assert ok.path == "/render/a.mjpeg?token=t"
    assert ok.headers["Origin"] == "o"
    for bad in (
        b"POST /render/a.mjpeg HTTP/1.1\r\n\r\n",
        b"GET /render/a.mjpeg HTTP/1.0\r\n\r\n",
        b"GET /render/a.mjpeg HTTP/1.1\r\n" + b"X: y\r\n" * 200 + b"\r\n",
        b"GET /render/a.mjpeg HTTP/1.1\r\nbad header line\r\n\r\n",
    ):
        with pytest.raises(RequestHeadError):
            parse_request_head(bad)
