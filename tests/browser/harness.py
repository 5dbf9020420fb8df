"""A real bridge process and real speech for browser tests and the documentation screenshots."""

from __future__ import annotations

import http.client
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import soundfile

from agent_bridge.testing import Mosquitto, spare_port
from schemas import Topics

CHROMIUM = Path(os.environ.get("EMOMORPH_CHROMIUM", "/usr/bin/chromium"))
#: Flags that let headless Chromium run WebGL 2 on SwiftShader in a container.
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--enable-unsafe-swiftshader",
    "--autoplay-policy=no-user-gesture-required",
]


class HarnessError(RuntimeError):
    """A component the harness needs is missing or did not start."""


@dataclass
class Bridge:
    """An ``emomorph serve`` process on a port of 127.0.0.1."""

    broker: Mosquitto
    port: int = 0
    process: subprocess.Popen[bytes] | None = None
    log: Path = field(default_factory=lambda: Path(os.devnull))
    #: More ``emomorph serve`` flags (``--render``, say).
    extra_args: tuple[str, ...] = ()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def start(self, port: int | None = None, timeout: float = 30.0) -> None:
        """Starts the bridge on ``port`` (or a random free one); waits for ``/healthz``."""
        exe = shutil.which("emomorph", path=str(Path(sys.executable).parent)) or "emomorph"
        for _ in range(10):
            candidate = port or spare_port()
            with self.log.open("ab") as log:
                proc = subprocess.Popen(
                    [
                        exe,
                        "serve",
                        "--broker",
                        self.broker.url,
                        "--http",
                        f"127.0.0.1:{candidate}",
                        *self.extra_args,
                    ],
                    stdout=log,
                    stderr=subprocess.STDOUT,
                )
            try:
                healthy = self._wait_healthy(candidate, proc, timeout)
            except BaseException:
                self._terminate(proc)  # interrupted (a timeout, Ctrl-C): leave no bridge behind
                raise
            if healthy:
                self.port, self.process = candidate, proc
                return
            self._terminate(proc)
            if port:  # a restart on a fixed port: the old socket may linger briefly
                time.sleep(0.3)
        raise HarnessError(f"emomorph serve did not start; log: {self.log.read_text()[-2000:]}")

    @staticmethod
    def _wait_healthy(port: int, proc: subprocess.Popen[bytes], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if proc.poll() is not None:
                return False
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=1) as reply:
                    if reply.status == 200:
                        return True
            except (OSError, http.client.HTTPException):  # URLError is an OSError
                time.sleep(0.1)
        return False

    @staticmethod
    def _terminate(proc: subprocess.Popen[bytes]) -> None:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def stop(self) -> None:
        """Stops the bridge by its pid (SIGTERM, then SIGKILL)."""
        if self.process is not None:
            self._terminate(self.process)
            self.process = None

    def warm_face(self, timeout: float = 180.0) -> int:
        """Fetches ``/models/face.glb`` once, so the bridge builds and caches the default face
        before a page waits for it; returns its size in bytes.

        The bridge answers HTTP within its 10 s opening handshake limit; a first build slower than
        that drops the connection while the build goes on in its thread, so this asks again.
        """
        deadline = time.monotonic() + timeout
        while True:
            try:
                with urllib.request.urlopen(f"{self.url}/models/face.glb", timeout=30) as reply:
                    return len(reply.read())
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(1.0)

    def restart(self) -> None:
        """Stops the bridge and starts a new process on the same port."""
        port = self.port
        self.stop()
        self.start(port)

    def agents(self) -> Any:
        with urllib.request.urlopen(f"{self.url}/agents", timeout=5) as reply:
            return json.load(reply)

    def publish_wav(self, agent: str, utterance: str, wav: bytes) -> None:
        """Publishes one whole utterance on ``eca/{agent}/utterance/{utterance}/wav`` (QoS 1)."""
        exe = shutil.which("mosquitto_pub")
        if exe is None:
            raise HarnessError("mosquitto_pub not found (apt-get install mosquitto-clients)")
        subprocess.run(
            [
                str(exe),
                "-h",
                "127.0.0.1",
                "-p",
                str(self.broker.port),
                "-q",
                "1",
                "-t",
                Topics().wav(agent, utterance),
                "-s",
            ],
            input=wav,
            check=True,
            timeout=10,
        )


def ravdess_wav(
    ravdess: Path, emotion: str, intensity: str = "strong", actor: int = 1, clips: int = 1
) -> bytes:
    """The first ``clips`` RAVDESS clips of one actor, emotion and intensity, one after the other,
    as 16-bit PCM WAV bytes (what an agent's TTS would publish)."""
    parts: list[np.ndarray] = []
    rate = 0
    with (ravdess / "labels.csv").open() as labels:
        header = labels.readline().strip().split(",")
        for line in labels:
            row = dict(zip(header, line.strip().split(","), strict=False))
            if (
                row["emotion"] == emotion
                and row["intensity"] == intensity
                and int(row["actor"]) == actor
            ):
                samples, rate = soundfile.read(ravdess / row["path"], dtype="int16")
                parts.append(np.asarray(samples))
                if len(parts) == clips:
                    out = io.BytesIO()
                    soundfile.write(
                        out, np.concatenate(parts), rate, format="WAV", subtype="PCM_16"
                    )
                    return out.getvalue()
    raise LookupError(f"no {clips} {intensity} {emotion} clips of actor {actor} in {ravdess}")


#: Records each influence's (and, for a VRM, each expression's) peak while the page animates,
#: so a test sees motion it did not sample.
TRACK_PEAKS = """() => {
    window.__peaks = {};
    const step = () => {
        const e = window.emomorph;
        for (const [name, value] of Object.entries({...e.influences(), ...e.morphs()})) {
            window.__peaks[name] = Math.max(window.__peaks[name] ?? 0, value);
        }
        requestAnimationFrame(step);
    };
    step();
}"""


@dataclass
class Viewer:
    """A page showing the viewer, with what it logged."""

    page: Any
    errors: list[str]

    def wait_live(self, timeout_ms: float = 60000) -> None:
        """Waits until the model is loaded and a rig has arrived."""
        self.page.wait_for_function(
            "() => window.emomorph && window.emomorph.ready && window.emomorph.state === 'live'",
            timeout=timeout_ms,
        )

    def wait_drawn(self, timeout_ms: float = 30000) -> None:
        """Waits until the page has drawn its latest change."""
        self.page.wait_for_function("() => window.emomorph.drawn", timeout=timeout_ms)

    def hook(self, expression: str) -> Any:
        """Evaluates ``expression`` with ``window.emomorph`` as ``e``."""
        return self.page.evaluate(
            f"(() => {{ const e = window.emomorph; return {expression}; }})()"
        )

    def track_peaks(self) -> None:
        """From now on, record every influence's peak in the page (see :meth:`wait_for_peak`)."""
        self.page.evaluate(TRACK_PEAKS)

    def wait_for_peak(self, names: list[str], above: float, timeout_s: float) -> dict[str, float]:
        """Waits until one of ``names`` peaked above ``above`` since :meth:`track_peaks`, at
        most ``timeout_s``; returns every peak (the caller asserts on them)."""
        deadline = time.monotonic() + timeout_s
        peaks: dict[str, float] = {}
        while time.monotonic() < deadline:
            peaks = self.page.evaluate("window.__peaks")
            if any(peaks.get(name, 0.0) > above for name in names):
                break
            time.sleep(0.2)
        return peaks

    def canvas_png(self) -> bytes:
        return bytes(self.page.locator("#stage canvas").screenshot())
