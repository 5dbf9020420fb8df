"""`emomorph lipsync`: the JSON contract, frame rates, the plot and the errors."""

from __future__ import annotations

import io
import json
import math
import wave

import numpy as np
import pytest

from agent_bridge.cli import main
from predictor.visemes import VISEMES


def _wav(path, seconds: float, rate: int = 22_050) -> None:
    """A vowel-like buzz with a pause, as 16-bit PCM WAV."""
    t = np.arange(int(seconds * rate)) / rate
    x = 0.3 * np.sign(np.sin(2 * np.pi * 130 * t)) * (np.sin(2 * np.pi * 2 * t) > 0)
    buf = io.BytesIO()
    with wave.open(buf, "wb") as w:
        w.setnchannels(1)
        w.setsampwidth(2)
        w.setframerate(rate)
        w.writeframes((x * 32767).astype("<i2").tobytes())
    path.write_bytes(buf.getvalue())


def test_json_contract_one_line_per_file(tmp_path, capsys) -> None:
    """--json prints {file, fps, visemes, frames} per file in order; frame i at i/fps s, 15
    weights each in [0, 1]."""
    a, b = tmp_path / "a.wav", tmp_path / "b.wav"
    _wav(a, 1.0)
    _wav(b, 0.55)
    assert main(["lipsync", "--json", str(a), str(b)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    first, second = (json.loads(line) for line in lines)
    assert set(first) == {"file", "fps", "visemes", "frames"}
    assert first["file"] == str(a)
    assert second["file"] == str(b)
    assert first["fps"] == 100
    assert first["visemes"] == list(VISEMES)
    assert len(first["frames"]) == 100
    assert len(second["frames"]) == 55
    w = np.asarray(first["frames"])
    assert w.shape == (100, 15)
    assert np.isfinite(w).all()
    assert w.min() >= 0.0
    assert w.max() <= 1.0


def test_fps_resamples_the_track(tmp_path, capsys) -> None:
    """--fps 30 gives ceil(duration * 30) frames; a bad rate is a usage error (exit 2)."""
    a = tmp_path / "a.wav"
    _wav(a, 1.0)
    assert main(["lipsync", "--json", "--fps", "30", str(a)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fps"] == 30
    assert len(out["frames"]) == math.ceil(1.0 * 30)
    with pytest.raises(SystemExit) as exc:
        main(["lipsync", "--fps", "0", str(a)])
    assert exc.value.code == 2


def test_errors_as_predict_gives_them(tmp_path, capsys) -> None:
    """A missing file, bytes that are not audio and audio over the length limit each give one
    error line with the predictor's code; the good file is still done; exit status 1."""
    good, junk, long = tmp_path / "good.wav", tmp_path / "junk.wav", tmp_path / "long.wav"
    _wav(good, 0.3)
    junk.write_bytes(b"RIFF not really a wave file at all")
    _wav(long, 61.0, rate=8_000)
    missing = tmp_path / "missing.wav"
    files = [str(missing), str(junk), str(long), str(good)]
    assert main(["lipsync", "--json", *files]) == 1
    lines = [json.loads(line) for line in capsys.readouterr().out.strip().splitlines()]
    assert [line["file"] for line in lines] == files
    assert lines[0]["error"]["code"] == "bad_audio"
    assert lines[1]["error"]["code"] == "bad_audio"
    assert lines[2]["error"]["code"] == "too_large"
    assert "frames" in lines[3]
    assert main(["lipsync", str(missing)]) == 1
    assert "error (bad_audio)" in capsys.readouterr().err


def test_text_summary_and_plot(tmp_path, capsys) -> None:
    """Without --json a summary line per file; --plot writes a PNG."""
    pytest.importorskip("matplotlib")
    a = tmp_path / "a.wav"
    _wav(a, 0.8)
    png = tmp_path / "track.png"
    assert main(["lipsync", "--plot", str(png), str(a)]) == 0
    out = capsys.readouterr()
    assert "80 frames at 100 fps" in out.out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_model_file_is_reported(tmp_path, capsys) -> None:
    """--model naming no model is exit 2 with the file named."""
    a = tmp_path / "a.wav"
    _wav(a, 0.2)
    assert main(["lipsync", "--model", str(tmp_path / "nope"), str(a)]) == 2
    assert "nope" in capsys.readouterr().err
