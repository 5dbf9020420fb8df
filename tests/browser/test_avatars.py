"""Avatars as people bring them, in real Chromium against a real bridge and real speech:
VRM 0.x and 1.0, meshopt- and Draco-compressed glTF, KTX2 and WebP textures, full bodies, and
files dropped on the page."""

from __future__ import annotations

import base64
import io
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import soundfile

from tests.browser.conftest import AVATARS
from tests.browser.harness import Bridge, Viewer, ravdess_wav

#: A page with a full-body avatar plus a clip's analysis took 15-60 s on the two-core machine
#: at a load average of 15-20, past the suite's 120 s default once the bridge's first start is
#: added; these tests get more.
pytestmark = [pytest.mark.browser, pytest.mark.broker, pytest.mark.timeout(300)]

#: Drops a file (name, base64 bytes) on the page as a user's drag and drop would.
DROP = """([name, data]) => {
    const bytes = Uint8Array.from(atob(data), (c) => c.charCodeAt(0));
    const transfer = new DataTransfer();
    transfer.items.add(new File([bytes], name));
    for (const type of ["dragover", "drop"]) {
        document.body.dispatchEvent(
            new DragEvent(type, {dataTransfer: transfer, bubbles: true, cancelable: true}));
    }
}"""
EMOTIONS = ("happy", "sad", "angry", "surprised")


def _arms_down(viewer: Viewer) -> None:
    """Both hands hang well below their shoulders (the file is in a T-pose)."""
    for side in ("left", "right"):
        shoulder = viewer.hook(f"e.bone('{side}UpperArm')")
        elbow = viewer.hook(f"e.bone('{side}LowerArm')")
        assert shoulder is not None and elbow is not None, side
        drop = shoulder["position"][1] - elbow["position"][1]
        assert drop > 0.2, f"{side} elbow only {drop:.2f} m below the shoulder"


@pytest.mark.data
def test_vrm1_meshopt_is_driven_by_expression_presets(
    open_viewer: Callable[..., Viewer], bridge: Bridge, ravdess: Path, unique_id: str
) -> None:
    """A meshopt-compressed VRoid-style VRM 1.0 loads without console errors, offers its
    expression presets in the hello, gets a ``vrm`` rig of them, hangs its arms, and an angry
    clip moves its emotion expressions and, through them, the ``Fcl_*`` morph targets."""
    viewer = open_viewer(f"?agent={unique_id}&model=/test-models/vroid_v1_meshopt.vrm")
    viewer.wait_live(timeout_ms=120000)
    model = viewer.hook("e.model()")
    assert model["vrm"] == "1" and model["toon"] and model["springs"] > 0
    assert {"happy", "angry", "sad", "surprised", "aa", "blink"} <= set(viewer.hook("e.targets"))
    rig = viewer.hook("e.rig")
    assert rig["profile"] == "vrm"
    assert {"happy", "angry", "aa"} <= set(rig["targets"])
    _arms_down(viewer)
    viewer.track_peaks()

    bridge.publish_wav(unique_id, f"{unique_id}-angry", ravdess_wav(ravdess, "angry"))
    peaks = viewer.wait_for_peak(list(EMOTIONS), 0.15, 60)
    assert max(peaks.get(name, 0.0) for name in EMOTIONS) > 0.15, peaks
    shapes = ("Fcl_ALL_Joy", "Fcl_ALL_Angry", "Fcl_ALL_Sorrow", "Fcl_ALL_Surprised")
    assert max(peaks.get(name, 0.0) for name in shapes) > 0.1, peaks
    # The expression may rise before the first open vowel does (frames come in bursts on a
    # loaded machine): wait for the mouth on its own.
    peaks = viewer.wait_for_peak(["Fcl_MTH_A"], 0.05, 30)
    assert peaks.get("Fcl_MTH_A", 0.0) > 0.05, f"the mouth did not move: {peaks}"
    assert viewer.errors == []


def test_vrm0_presets_face_the_camera(open_viewer: Callable[..., Viewer]) -> None:
    """A VRM 0.x file (facing -Z, presets ``joy``/``a``/``blink``) is turned to face the camera
    and its presets answer to VRM 1.0 names; VRM 0.x has no override rules, so happy and blink
    both show in full."""
    viewer = open_viewer("?model=/test-models/vroid_v0.vrm&pose=happy:1,blink:1,aa:0.5&hud=0")
    viewer.page.wait_for_function(
        "() => window.emomorph.ready && window.emomorph.drawn", timeout=120000
    )
    assert viewer.hook("e.model().vrm") == "0"
    viewer.page.wait_for_function("() => window.emomorph.morphs().Fcl_ALL_Joy > 0.99")
    morphs = viewer.hook("e.morphs()")
    assert morphs["Fcl_EYE_Close"] > 0.99
    assert 0.45 < morphs["Fcl_MTH_A"] < 0.55
    head = viewer.hook("e.bone('head')")["position"]
    eye = viewer.hook("e.bone('leftEye')")["position"]
    assert eye[2] > head[2], "the face looks away from the camera (+Z)"
    _arms_down(viewer)
    assert viewer.errors == []


@pytest.mark.data
@pytest.mark.parametrize("name", ["rpm_meshopt.glb", "rpm_draco.glb"])
def test_compressed_glb_is_driven(
    name: str,
    open_viewer: Callable[..., Viewer],
    bridge: Bridge,
    ravdess: Path,
    unique_id: str,
) -> None:
    """A Ready Player Me-style full body (ARKit and Oculus names), meshopt- or
    Draco-compressed, loads without console errors, is framed on its head with arms down,
    and an angry clip moves its ARKit targets and turns its head bone."""
    viewer = open_viewer(f"?agent={unique_id}&model=/test-models/{name}")
    viewer.wait_live(timeout_ms=120000)
    assert viewer.hook("e.profile") == "arkit"
    assert viewer.hook("e.model().head") == "Head"
    _arms_down(viewer)
    viewer.track_peaks()
    bridge.publish_wav(unique_id, f"{unique_id}-angry", ravdess_wav(ravdess, "angry"))
    moving = ["browDownLeft", "jawOpen", "eyeWideLeft", "mouthFrownLeft"]
    peaks = viewer.wait_for_peak(moving, 0.1, 60)
    assert max(peaks.get(n, 0.0) for n in moving) > 0.1, peaks
    # pose.head turns its head bone (nods on the stressed syllables, drift at rest).
    viewer.page.evaluate("window.__head = window.emomorph.bone('head').quaternion")
    viewer.page.wait_for_function(
        """() => window.emomorph.bone('head').quaternion
            .some((v, i) => Math.abs(v - window.__head[i]) > 1e-3)""",
        timeout=15000,
    )
    assert viewer.errors == []


@pytest.mark.parametrize(("name", "compressed"), [("rpm_ktx2.glb", True), ("rpm_webp.glb", False)])
def test_compressed_textures_load(
    name: str, compressed: bool, open_viewer: Callable[..., Viewer]
) -> None:
    """KTX2 (Basis, transcoded on the GPU format the browser offers) and WebP textures load
    with their decoders served by the bridge, at full size, without console errors."""
    viewer = open_viewer(f"?model=/test-models/{name}&pose=happy:1&hud=0")
    viewer.page.wait_for_function(
        "() => window.emomorph.ready && window.emomorph.drawn", timeout=120000
    )
    maps = viewer.hook("e.model().maps")
    assert {"compressed": compressed, "width": 256, "height": 128} in maps, maps
    assert viewer.errors == []


def test_dropped_files_load_locally_or_say_why_not(open_viewer: Callable[..., Viewer]) -> None:
    """A .vrm dropped on the page replaces the model (read in the page, nothing sent) and
    keeps the VRM 1.0 file's rule that happy blocks blinking; a file that is not a model, and
    a broken .glb, each get a message naming the file and the reason, and the model stays."""
    viewer = open_viewer("?model=/test-models/rpm_meshopt.glb&pose=happy:1,blink:1")
    viewer.page.wait_for_function("() => window.emomorph.ready", timeout=120000)
    requests: list[str] = []
    viewer.page.on("request", lambda r: requests.append(r.url))
    vrm = (AVATARS / "vroid_v1_meshopt.vrm").read_bytes()
    viewer.page.evaluate(DROP, ["mine.vrm", base64.b64encode(vrm).decode()])
    viewer.page.wait_for_function("() => window.emomorph.model().vrm === '1'", timeout=60000)
    assert viewer.hook("e.modelUrl") == "mine.vrm"
    assert viewer.hook("e.bound") == ["happy", "blink"]
    viewer.page.wait_for_function("() => window.emomorph.morphs().Fcl_ALL_Joy > 0.99")
    assert viewer.hook("e.morphs().Fcl_EYE_Close") == 0.0, "overrideBlink did not block"
    assert not [url for url in requests if "mine.vrm" in url], "the file was sent somewhere"

    message = viewer.page.locator("#hud .message[data-kind='load-error']")
    viewer.page.evaluate(DROP, ["notes.txt", base64.b64encode(b"hello").decode()])
    message.wait_for(state="visible", timeout=10000)
    assert 'Cannot load "notes.txt": not a .glb, .gltf or .vrm file' in message.inner_text()

    broken = (AVATARS / "rpm_meshopt.glb").read_bytes()[:5000]
    viewer.page.evaluate(DROP, ["broken.glb", base64.b64encode(broken).decode()])
    viewer.page.wait_for_function(
        "() => (window.emomorph.message || '').includes('broken.glb')", timeout=30000
    )
    text = viewer.hook("e.message")
    assert text.startswith('Cannot load "broken.glb": ') and len(text) > 30, text
    assert viewer.hook("e.model().vrm") == "1", "the shown model was replaced"
    errors = [e for e in viewer.errors if "broken.glb" not in e]
    assert errors == []


#: Records, at every animation frame, where the face is in the utterance shown and the head
#: mesh's own viseme_PP and viseme_aa influences (three.js morphTargetInfluences).
TRACK_LIPS = """() => {
    window.__lips = [];
    const step = () => {
        const sync = window.emomorph.sync();
        if (sync.utterance && sync.face !== null) {
            // influences(): each mesh's morphTargetInfluences read through its dictionary.
            const w = window.emomorph.influences();
            window.__lips.push([sync.utterance, sync.face, w.viseme_PP ?? 0, w.viseme_aa ?? 0]);
        }
        requestAnimationFrame(step);
    };
    step();
}"""
#: RAVDESS actor 1, happy, strong: "Kids are talking by the door" (a demo clip).
DEMO_CLIP = Path(__file__).parents[2] / "agent_bridge/demo_clips/03-01-03-02-01-01-01.flac"


def _closure_of_by() -> float:
    """When the bridge's engine shuts the lips for "by" in the demo clip (seconds into the
    utterance): the strongest viseme_PP in the second half of its sentence."""
    import predictor
    from agent_bridge.analysis.backend import ShippedPredictor
    from agent_bridge.animation import Engine

    extraction = ShippedPredictor().extract_audio(DEMO_CLIP.read_bytes(), name=DEMO_CLIP.name)
    analysis = predictor.predict(extraction, agent="a", utterance="u")
    engine = Engine()
    engine.feed(analysis, 0.0)
    sentence = analysis.sentences[-1]
    start = sentence.start + 0.5 * (sentence.end - sentence.start)
    times = [start + i / 100 for i in range(round((sentence.end - start) * 100))]
    return max(times, key=lambda t: engine.channels_at(t)["viseme_PP"])


def test_viseme_avatar_shuts_its_lips_on_by(
    open_viewer: Callable[..., Viewer], bridge: Bridge, unique_id: str
) -> None:
    """A Ready Player Me-style head under the oculus profile: the demo clip drives its own
    viseme_* morph targets, viseme_PP over 0.5 on the mesh within 0.15 s of the closure of "by"
    (the page draws 10-30 frames a second on SwiftShader, so the clip is played up to three
    times until a drawn frame falls on the closure), and at most 0.2 on the median drawn frame
    (the lips are not shut throughout)."""
    viewer = open_viewer(f"?agent={unique_id}&model=/test-models/rpm_meshopt.glb&profile=oculus")
    viewer.page.set_viewport_size({"width": 360, "height": 270})  # more frames drawn a second
    viewer.wait_live(timeout_ms=120000)
    rig = viewer.hook("e.rig")
    assert rig["profile"] == "oculus"
    assert {"viseme_PP", "viseme_aa", "viseme_O", "jawOpen"} <= set(rig["targets"])
    viewer.page.evaluate(TRACK_LIPS)
    samples, rate = soundfile.read(DEMO_CLIP, dtype="int16")
    wav = io.BytesIO()
    soundfile.write(wav, samples, rate, format="WAV", subtype="PCM_16")
    by = _closure_of_by()
    closed: list[float] = []
    drawn: list[tuple[float, float]] = []
    for play in range(3):
        utterance = f"{unique_id}-by-{play}"
        bridge.publish_wav(unique_id, utterance, wav.getvalue())
        viewer.page.wait_for_function(
            f"""() => window.__lips.some(([u, t]) => u === {utterance!r} && t > {by + 0.6})""",
            timeout=90000,
        )
        lips = [(t, pp) for u, t, pp, _ in viewer.page.evaluate("window.__lips") if u == utterance]
        drawn += lips
        closed = [pp for t, pp in lips if abs(t - by) <= 0.15]
        if closed and max(closed) > 0.5:
            break
    trace = [(round(t, 2), round(pp, 2)) for t, pp in drawn]
    assert closed and max(closed) > 0.5, (by, trace)
    assert float(np.median([pp for _, pp in drawn])) <= 0.2, trace
    assert viewer.errors == []
