"""The viewer in real Chromium against a real bridge, a real broker and real speech."""

from __future__ import annotations

import io
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import soundfile
from PIL import Image

from tests.browser.harness import Bridge, Viewer, ravdess_wav
from tests.browser.models import ARKIT_HEAD_NAMES, ARKIT_JAW_NAME

#: The module's first test also pays for the bridge building the default face, which took
#: over 120 s at a load average above 20 on the two-core machine.
pytestmark = [pytest.mark.browser, pytest.mark.broker, pytest.mark.timeout(300)]


#: Pauses the face at the first animation frame where an emotion target is above 0.15; true
#: once paused.
FREEZE_WHEN_EXPRESSIVE = """() => {
    const moved = ["happy", "sad", "angry", "afraid", "surprised"]
        .some((name) => (window.emomorph.influences()[name] ?? 0) > 0.15);
    if (moved) window.emomorph.pause();
    return moved;
}"""


def _pixels(png: bytes) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=np.float32)


def _in_step(viewer: Viewer, within_s: float = 0.5) -> dict[str, Any]:
    """``e.sync()`` once sound and face are within 0.1 s, or the last one after ``within_s``.

    When frames start coming later the face's clock moves back at once and the sound follows
    at the next displayed frame; at a load of 4 a sample between the two saw them 0.56 s apart
    and the next, 0.5 s later, 0.02 s. A sound that does not follow stays apart.
    """
    deadline = time.monotonic() + within_s
    while True:
        sync: dict[str, Any] = viewer.hook("e.sync()")
        apart = None if sync["audio"] is None else abs(sync["audio"] - sync["face"])
        if (apart is not None and apart < 0.1) or time.monotonic() > deadline:
            return sync
        time.sleep(0.02)


def test_page_loads_without_console_errors(open_viewer: Callable[..., Viewer]) -> None:
    """The default page loads the bridge's face, gets a rig, receives frames, shows its agent in
    the selector, logs no error."""
    viewer = open_viewer()
    viewer.wait_live()
    viewer.page.wait_for_function("() => window.emomorph.stats().framesReceived > 10")
    assert viewer.hook("e.profile") == "emotion"  # the paper's per-emotion targets
    assert viewer.hook("e.targets.length") > 0
    assert viewer.hook("e.bound.length") > 0
    assert viewer.hook("e.message") is None
    assert viewer.page.locator("#hud .agent").input_value() == viewer.hook("e.agent")
    # The default face has no bones: pose.head turns it whole, and at rest it still moves.
    assert viewer.hook("e.model().turnsWhole")
    viewer.page.evaluate("window.__rest = window.emomorph.model().rootQuaternion")
    viewer.page.wait_for_function(
        """() => window.emomorph.model().rootQuaternion
            .some((v, i) => Math.abs(v - window.__rest[i]) > 1e-4)""",
        timeout=10000,
    )
    assert viewer.errors == []


@pytest.mark.data
def test_angry_utterance_moves_the_face(
    open_viewer: Callable[..., Viewer], bridge: Bridge, ravdess: Path, unique_id: str
) -> None:
    """A strong angry clip published on MQTT moves the default face, anger most of the five
    emotions, the rendered face differs from neutral, and with audio on the clip plays in step
    with the face."""
    viewer = open_viewer(f"?agent={unique_id}&hud=0&audio=1")
    viewer.wait_live()
    viewer.wait_drawn()
    neutral_influences = viewer.hook("e.influences()")
    neutral = _pixels(viewer.canvas_png())

    # Four sentences (about 8.5 s): on a loaded machine the fetch alone has taken 3.5 s, and the
    # two samples below must both fall inside the clip.
    wav = ravdess_wav(ravdess, "angry", clips=2)
    duration = soundfile.info(io.BytesIO(wav)).duration
    bridge.publish_wav(unique_id, f"{unique_id}-angry", wav)
    # Sound and face stay together: the clip starts where the face is (what a slow machine
    # spent fetching it is skipped, not added) and then follows the face's clock, which moves
    # back when frames start coming later. A screenshot holds the page's main thread, so this is
    # checked before any.
    viewer.page.wait_for_function("() => window.emomorph.stats().audioStarted > 0", timeout=30000)
    stats = viewer.hook("e.stats()")
    assert stats["audioError"] is None
    first = _in_step(viewer)
    time.sleep(0.5)
    second = _in_step(viewer)
    for sync in (first, second):
        assert sync["utterance"] == f"{unique_id}-angry"
        assert sync["audio"] is not None, (first, second, stats)
        assert abs(sync["audio"] - sync["face"]) < 0.1, (first, second, viewer.hook("e.stats()"))
    assert second["audio"] - first["audio"] > 0.3, (first, second)
    # The sound started inside the clip, where the face was: what the fetch cost is skipped (a
    # fraction of a second on an idle machine, up to 3.5 s at a load of 4 on two cores).
    assert 0.0 <= stats["audioOffset"] < duration, stats
    # Hold the face in the same animation frame the expression shows, so that a screenshot
    # (which takes a while on SwiftShader) sees it before it fades.
    viewer.page.wait_for_function(FREEZE_WHEN_EXPRESSIVE, timeout=60000, polling="raf")
    viewer.wait_drawn()
    held = viewer.hook("e.influences()")
    driven = _pixels(viewer.canvas_png())
    assert max(abs(held[n] - neutral_influences[n]) for n in held) > 0.15
    emotions = {n: held[n] for n in ("happy", "sad", "angry", "afraid", "surprised")}
    assert max(emotions, key=emotions.__getitem__) == "angry", emotions
    changed = np.abs(driven - neutral).max(axis=2) > 24
    assert changed.mean() > 0.001, f"only {changed.mean():.4%} of pixels changed"
    assert viewer.hook("e.lastSentence.utterance") == f"{unique_id}-angry"
    assert viewer.hook("e.stats().audioStarted") == 1
    assert viewer.errors == []


@pytest.mark.data
def test_arkit_avatar_with_name_variants_is_driven(
    open_viewer: Callable[..., Viewer], bridge: Bridge, ravdess: Path, unique_id: str
) -> None:
    """An avatar spelling ARKit names its own way (``blendShape1.mouthSmile_L``, ``JawOpen``,
    two meshes) gets a rig of its own names and is driven through them."""
    viewer = open_viewer(f"?agent={unique_id}&model=/test-models/arkit_head.glb")
    viewer.wait_live()
    assert viewer.hook("e.profile") == "arkit"
    viewer.page.wait_for_function(
        "() => window.emomorph.rig.targets.includes('JawOpen')", timeout=10000
    )
    rig = viewer.hook("e.rig")
    variants = {*ARKIT_HEAD_NAMES.values(), ARKIT_JAW_NAME}
    assert "JawOpen" in rig["targets"]
    assert {"blendShape1.mouthSmile_L", "Face.browInnerUp"} <= set(rig["targets"])
    assert set(rig["targets"]) <= variants
    viewer.track_peaks()

    bridge.publish_wav(unique_id, f"{unique_id}-talk", ravdess_wav(ravdess, "angry"))
    peaks = viewer.wait_for_peak(["JawOpen"], 0.05, 30)
    assert peaks.get("JawOpen", 0.0) > 0.05, f"the jaw did not move: {peaks}"
    assert peaks.get(ARKIT_JAW_NAME, 0.0) > 0.05, "the second mesh's jaw target did not move"
    assert viewer.errors == []


def test_model_without_matching_targets_shows_message(open_viewer: Callable[..., Viewer]) -> None:
    """A model whose morph targets no profile knows gets a clear message on the page."""
    viewer = open_viewer("?model=/test-models/unmatched_model.glb")
    viewer.wait_live()
    message = viewer.page.locator("#hud .message[data-kind='no-targets']")
    message.wait_for(state="visible", timeout=10000)
    assert "none of the rig's morph targets" in message.inner_text()
    assert "Key 1" in message.inner_text()
    assert viewer.hook("e.bound") == []


def test_reconnects_after_bridge_restart(
    open_viewer: Callable[..., Viewer], bridge: Bridge
) -> None:
    """When the bridge goes away the page says so, retries with backoff, and is live again on
    the new process, taking frames whose seq starts over."""
    viewer = open_viewer("?model=/test-models/emotion_head.glb")
    viewer.wait_live()
    bridge.stop()
    viewer.page.wait_for_function("() => window.emomorph.state === 'reconnecting'", timeout=10000)
    assert "reconnecting" in viewer.page.locator("#hud .state").inner_text()
    bridge.start(bridge.port)
    viewer.page.wait_for_function(
        "() => window.emomorph.state === 'live' && window.emomorph.stats().connections === 2",
        timeout=30000,
    )
    before = viewer.hook("e.stats().framesReceived")
    viewer.page.wait_for_function(
        f"() => window.emomorph.stats().framesReceived > {before + 10}", timeout=10000
    )
    errors = [
        e for e in viewer.errors if "WebSocket" not in e and "ERR_CONNECTION_REFUSED" not in e
    ]
    assert errors == []
