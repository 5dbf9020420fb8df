"""Development stand-in for the bridge's viewer port, for working on viewer/ alone.

Not part of the product and not used by the tests (they run the real bridge). It serves the same
paths as the bridge (``/``, ``/node_modules/``, ``/models/face.glb``, ``/agents``, ``/ws/{agent}``,
``/audio/{agent}/{utterance}.wav``) and plays poses set by hand:

    .venv/bin/python dev-tools/viewer_dev_server.py --port 8766
    curl 'http://127.0.0.1:8766/dev/pose?agent=default&angry=1'
    curl 'http://127.0.0.1:8766/dev/say?agent=default&happy=0.8&seconds=3'
"""

from __future__ import annotations

import argparse
import asyncio
import io
import json
import math
import mimetypes
import re
import sys
import wave
from http import HTTPStatus
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

import numpy as np
from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.http11 import Request, Response

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "browser"))
import models  # noqa: E402

EMOTIONS = ("happy", "sad", "angry", "afraid", "surprised")
FPS = 30.0
# A rough ARKit decomposition, enough to see the page drive ARKit names.
ARKIT = {
    "happy": {
        "mouthSmileLeft": 1.0,
        "mouthSmileRight": 1.0,
        "cheekSquintLeft": 0.6,
        "cheekSquintRight": 0.6,
    },
    "sad": {"mouthFrownLeft": 1.0, "mouthFrownRight": 1.0, "browInnerUp": 0.8},
    "angry": {"browDownLeft": 1.0, "browDownRight": 1.0},
    "afraid": {"browInnerUp": 1.0, "eyeWideLeft": 0.8, "eyeWideRight": 0.8},
    "surprised": {
        "browInnerUp": 0.8,
        "browOuterUpLeft": 1.0,
        "browOuterUpRight": 1.0,
        "eyeWideLeft": 1.0,
        "eyeWideRight": 1.0,
        "jawOpen": 0.5,
    },
}
PROFILES = {
    "emotion": [*EMOTIONS, "mouthOpen"],
    "arkit": sorted({n for gains in ARKIT.values() for n in gains} | {"jawOpen"}),
}


def canonical(name: str) -> str:
    """Same reduction as MorphDriver.canonicalName in the viewer."""
    base = name
    cut = max(base.rfind("."), base.rfind("|"))
    if cut >= 0 and not re.fullmatch(r"[.|][LRlr]", base[cut:]):
        base = base[cut + 1 :]
    base = re.sub(
        r"[._\s-]([LRlr])$", lambda m: "Left" if m.group(1).upper() == "L" else "Right", base
    )
    return re.sub(r"[^a-z0-9]", "", base.lower())


class Agent:
    def __init__(self) -> None:
        self.pose = dict.fromkeys(EMOTIONS, 0.0)
        self.mouth = 0.0
        self.utterance: str | None = None
        self.until = 0.0
        self.count = 0
        self.sentences: list[dict[str, object]] = []


AGENTS: dict[str, Agent] = {"default": Agent(), "second": Agent()}


def channel_values(agent: Agent, profile: str) -> dict[str, float]:
    if profile == "emotion":
        return {**agent.pose, "mouthOpen": agent.mouth}
    out: dict[str, float] = {}
    for emotion, gains in ARKIT.items():
        for name, gain in gains.items():
            out[name] = min(1.0, out.get(name, 0.0) + gain * agent.pose[emotion])
    out["jawOpen"] = min(1.0, out.get("jawOpen", 0.0) + agent.mouth)
    return out


def wav_tone(seconds: float) -> bytes:
    rate = 16000
    t = np.arange(int(rate * seconds)) / rate
    pcm = (0.2 * np.sin(2 * np.pi * 220 * t) * 32767).astype("<i2")
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes(pcm.tobytes())
    return buf.getvalue()


def respond(status: int, body: bytes, content_type: str) -> Response:
    headers = Headers(
        [
            ("Content-Type", content_type),
            ("Content-Length", str(len(body))),
            ("Cache-Control", "no-store"),
        ]
    )
    return Response(status, HTTPStatus(status).phrase, headers, body)


def process_request(connection: ServerConnection, request: Request) -> Response | None:
    url = urlsplit(request.path)
    path = url.path
    query = {k: v[-1] for k, v in parse_qs(url.query).items()}
    if path.startswith("/ws/"):
        return None
    if path == "/agents":
        return respond(200, json.dumps(list(AGENTS)).encode(), "application/json")
    if path == "/models/face.glb":
        return respond(200, models.emotion_head(), "model/gltf-binary")
    if path in {"/dev/pose", "/dev/say"}:
        agent = AGENTS.setdefault(query.get("agent", "default"), Agent())
        for emotion in EMOTIONS:
            agent.pose[emotion] = float(query.get(emotion, 0.0))
        agent.mouth = float(query.get("mouthOpen", 0.0))
        if path == "/dev/say":
            agent.count += 1
            agent.utterance = f"u{agent.count}"
            agent.until = asyncio.get_running_loop().time() + float(query.get("seconds", 3))
            agent.sentences.append(
                {
                    "type": "sentence",
                    "version": 1,
                    "agent": query.get("agent", "default"),
                    "utterance": agent.utterance,
                    "sentence": 0,
                    "start": 0.0,
                    "end": float(query.get("seconds", 3)),
                    "magnitudes": dict(agent.pose),
                }
            )
        return respond(200, b"ok\n", "text/plain")
    match = re.fullmatch(r"/audio/[^/]+/([^/]+)\.wav", path)
    if match:
        return respond(200, wav_tone(3.0), "audio/wav")
    if path.startswith("/node_modules/"):
        file = ROOT / "viewer" / path.lstrip("/")
    else:
        file = ROOT / "viewer" / (path.lstrip("/") or "index.html")
    file = file.resolve()
    if not file.is_relative_to(ROOT / "viewer") or not file.is_file():
        return respond(404, b"not found\n", "text/plain")
    kind = mimetypes.guess_type(file.name)[0] or "application/octet-stream"
    if file.suffix == ".js":
        kind = "text/javascript"
    return respond(200, file.read_bytes(), kind)


async def handler(connection: ServerConnection) -> None:
    url = urlsplit(connection.request.path)
    name = url.path.removeprefix("/ws/")
    profile = parse_qs(url.query).get("profile", ["emotion"])[-1]
    if profile not in PROFILES:
        profile = "emotion"
    agent = AGENTS.setdefault(name, Agent())
    profile_names = PROFILES[profile]
    rig_names = list(profile_names)
    rig_source = {n: n for n in rig_names}
    await connection.send(
        json.dumps(
            {
                "type": "rig",
                "version": 1,
                "agent": name,
                "profile": profile,
                "fps": FPS,
                "targets": rig_names,
            }
        )
    )

    async def receive() -> None:
        nonlocal rig_names, rig_source
        async for raw in connection:
            hello = json.loads(raw)
            by_canonical = {canonical(n): n for n in profile_names}
            rig_source = {
                n: by_canonical[canonical(n)]
                for n in hello["targets"]
                if canonical(n) in by_canonical
            }
            rig_names = list(rig_source)
            matched = set(rig_source.values())
            await connection.send(
                json.dumps(
                    {
                        "type": "rig",
                        "version": 1,
                        "agent": name,
                        "profile": profile,
                        "fps": FPS,
                        "targets": rig_names,
                        "unmatched": [n for n in hello["targets"] if n not in rig_source],
                        "missing": [n for n in profile_names if n not in matched],
                    }
                )
            )

    receiver = asyncio.create_task(receive())
    loop = asyncio.get_running_loop()
    seq = 0
    sent_sentences = len(agent.sentences)
    try:
        while True:
            now = loop.time()
            while sent_sentences < len(agent.sentences):
                await connection.send(json.dumps(agent.sentences[sent_sentences]))
                sent_sentences += 1
            talking = agent.utterance is not None and now < agent.until
            if agent.utterance is not None and not talking:
                agent.utterance = None
            mouth = agent.mouth
            if talking:
                mouth = max(mouth, 0.5 + 0.5 * math.sin(now * 2 * math.pi * 3))
            values = channel_values(agent, profile) | {}
            if talking:
                key = "mouthOpen" if profile == "emotion" else "jawOpen"
                values[key] = mouth
            weights = [round(values.get(rig_source[n], 0.0), 4) for n in rig_names]
            await connection.send(
                json.dumps(
                    {
                        "type": "frame",
                        "seq": seq,
                        "t": round(now, 4),
                        "utterance": agent.utterance if talking else None,
                        "weights": weights,
                    }
                )
            )
            seq += 1
            await asyncio.sleep(1 / FPS)
    finally:
        receiver.cancel()


async def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--port", type=int, default=8766)
    args = parser.parse_args()
    async with serve(handler, "127.0.0.1", args.port, process_request=process_request) as server:
        print(f"viewer dev server on http://127.0.0.1:{args.port}/", flush=True)  # noqa: T201  # noqa: T201
        await server.serve_forever()


if __name__ == "__main__":
    asyncio.run(main())
