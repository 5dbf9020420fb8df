"""``emomorph render`` on a real RAVDESS utterance: a video with audio, or PNG frames."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from agent_bridge.cli import main

pytestmark = [pytest.mark.gl, pytest.mark.data]

#: Actor 3, happy, strong intensity, "Kids are talking by the door".
CLIP = "Actor_03/03-01-03-02-01-01-03.flac"


@pytest.mark.slow
def test_render_writes_png_frames(ravdess: Path, tmp_path: Path) -> None:
    """A folder --out gets one PNG per frame at 30 fps covering the audio and the relax tail."""
    out = tmp_path / "frames"
    assert main(["render", str(ravdess / CLIP), "--out", str(out), "--size", "48", "--quiet"]) == 0
    frames = sorted(out.glob("frame_*.png"))
    assert len(frames) >= 30 * 3  # the clip is about 3.9 s long


def test_render_writes_mp4_with_audio(ravdess: Path, tmp_path: Path) -> None:
    """An .mp4 --out holds an H.264 video stream and an AAC audio stream."""
    if shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None:
        pytest.skip("ffmpeg not installed; the PNG path is tested instead")
    out = tmp_path / "face.mp4"
    assert main(["render", str(ravdess / CLIP), "--out", str(out), "--size", "64", "--quiet"]) == 0
    probe = subprocess.run(
        ["ffprobe", "-v", "error", "-show_entries", "stream=codec_name", "-of", "json", str(out)],
        capture_output=True,
        check=True,
        timeout=60,
    )
    codecs = {s["codec_name"] for s in json.loads(probe.stdout)["streams"]}
    assert codecs == {"h264", "aac"}


def test_render_rejects_bad_audio(tmp_path: Path) -> None:
    """A file that is not audio exits 1 with a message, no traceback."""
    bad = tmp_path / "bad.wav"
    bad.write_bytes(b"RIFF not really")
    assert main(["render", str(bad), "--out", str(tmp_path / "x"), "--quiet"]) == 1


@pytest.mark.parametrize("profile", ["emotion", "arkit", "vrm", "oculus"])
def test_profiles_drive_every_profile_target_on_the_face(profile: str) -> None:
    """The emotion, arkit, vrm and oculus rigs find every target they drive on the default
    face."""
    from agent_bridge.animation import retarget
    from morph_gpu import TARGET_NAMES

    fitted = retarget(profile, TARGET_NAMES)
    # The default face has a tongue but no tongueOut shape yet (the arkit visemes drive a little).
    assert set(fitted.missing) <= {"tongueOut"}, fitted.missing
    assert len(fitted.rig.targets) >= 6


def test_render_turns_the_head_unless_the_config_says_not(ravdess: Path, tmp_path: Path) -> None:
    """The rendered head moves by pose.head (the crown of the head changes across frames); with
    ``[animation.head] enabled = false`` from --config it stays where it was (the eyes still
    move, the crown does not)."""
    import numpy as np
    from PIL import Image

    still = tmp_path / "still.toml"
    still.write_text("[animation.head]\nenabled = false\n")
    crowns = {}
    for name, extra in (("living", []), ("still", ["--config", str(still)])):
        out = tmp_path / name
        args = ["render", str(ravdess / CLIP), "--out", str(out), "--size", "64", "--quiet"]
        assert main([*args, "--agent", "narrator", *extra]) == 0
        frames = sorted(out.glob("frame_*.png"))
        crowns[name] = [np.asarray(Image.open(f).convert("RGB"), float)[:8] for f in frames]
    moved = {n: max(np.abs(c - cs[0]).mean() for c in cs) for n, cs in crowns.items()}
    assert moved["still"] == 0.0
    assert moved["living"] > 0.2
