"""The predictor on real RAVDESS speech: the CLI, the shipped model, train and evaluate."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from agent_bridge.cli import main
from predictor import extract_audio, load_default_model, new_adapter, predict
from schemas import EMOTIONS, EmotionMLDocument

pytestmark = pytest.mark.data


def test_predict_json_on_angry_strong_actor_01(
    ravdess: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`emomorph predict --json` on Actor_01's strong angry files: angry is the top emotion of
    most of them (chance is 1 in 5), one JSON line per file in order, magnitudes in 0..1."""
    files = sorted(str(p) for p in (ravdess / "Actor_01").glob("03-01-05-02-*.flac"))
    assert len(files) == 4
    assert main(["predict", "--json", *files]) == 0
    lines = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [line["file"] for line in lines] == files
    tops = []
    for line in lines:
        assert not line["no_speech"]
        assert set(line["magnitudes"]) == set(EMOTIONS)
        assert all(0.0 <= v <= 1.0 for v in line["magnitudes"].values())
        assert line["sentences"]
        tops.append(max(EMOTIONS, key=lambda e: line["magnitudes"][e]))
    assert tops.count("angry") >= 3


def test_predict_table_and_bad_file(
    ravdess: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The readable table names every file; a non-audio file is one error line, exit status 1."""
    bad = tmp_path / "notes.wav"
    bad.write_text("not audio")
    good = str(ravdess / "Actor_01" / "03-01-01-01-01-01-01.flac")
    assert main(["predict", "--adapt", "--speaker", "a1", good, str(bad)]) == 1
    captured = capsys.readouterr()
    assert good in captured.out
    assert "happy" in captured.out
    assert "notes.wav" in captured.err
    assert "bad_audio" in captured.err


def test_adaptation_accumulates_over_files(ravdess: Path) -> None:
    """With an adapter, each utterance updates its speaker's statistics."""
    model = load_default_model()
    adapter = new_adapter(model)
    for i, path in enumerate(sorted((ravdess / "Actor_02").glob("*.flac"))[:3]):
        ex = extract_audio(path.read_bytes(), name=str(path))
        analysis = predict(ex, agent="a2", utterance=f"u{i}", model=model, adapter=adapter)
        assert analysis.sentences
    assert adapter.stats("a2").count >= 3
    assert model.output_adaptation  # the shipped recipe adapts outputs as well
    assert adapter.outputs["a2"].count == adapter.stats("a2").count


def test_train_and_evaluate_commands(
    ravdess: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`emomorph train` (quick grid) on a small manifest writes a loadable model; `evaluate
    --mode fixed` prints the per-emotion table and writes the metrics JSON."""
    with (ravdess / "labels.csv").open(newline="") as f:
        rows = [
            r
            for r in csv.DictReader(f)
            if int(r["actor"]) <= 6 and r["repetition"] == "1" and r["statement"].startswith("Kids")
        ]
    manifest = tmp_path / "m.csv"
    with manifest.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["path", "speaker", "emotion", "intensity"])
        for r in rows:
            w.writerow([str(ravdess / r["path"]), r["actor"], r["emotion"], r["intensity"]])
    out = tmp_path / "model"
    cache = str(tmp_path / "cache")
    assert (
        main(
            [
                "train",
                str(manifest),
                "--out",
                str(out),
                "--grid",
                "quick",
                "--cache",
                cache,
                "--workers",
                "1",
            ]
        )
        == 0
    )
    assert (tmp_path / "model.npz").exists()
    report = tmp_path / "metrics.json"
    assert (
        main(
            [
                "evaluate",
                str(manifest),
                "--model",
                str(out),
                "--mode",
                "fixed",
                "--cache",
                cache,
                "--json",
                str(report),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "mean baseline" in text
    assert "angry" in text
    metrics = json.loads(report.read_text())["metrics"]
    assert set(metrics["model"]["r"]) == set(EMOTIONS)
    assert np.isfinite(metrics["model"]["mean_rmse"])


def test_train_augment_records_copies_and_evaluate_reuses_them(
    ravdess: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`emomorph train --augment` stores the copies in the model; `evaluate --mode fixed`
    re-fits with the same copies (named in its JSON report)."""
    from predictor import load_model
    from predictor.augment import DEFAULT_AUGMENTATIONS, augmentations_from_meta

    with (ravdess / "labels.csv").open(newline="") as f:
        rows = [
            r
            for r in csv.DictReader(f)
            if int(r["actor"]) <= 5
            and r["repetition"] == "1"
            and r["statement"].startswith("Kids")
            and r["intensity"] == "strong"
            and r["emotion"] != "disgust"  # left out by the label mapping
        ]  # 5 actors: evaluate's fixed mode folds by 5 speakers
    manifest = tmp_path / "m.csv"
    with manifest.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["path", "speaker", "emotion", "intensity"])
        for r in rows:
            w.writerow([str(ravdess / r["path"]), r["actor"], r["emotion"], r["intensity"]])
    out, cache = tmp_path / "model", str(tmp_path / "cache")
    common = ["--cache", cache, "--workers", "1"]
    train = ["train", str(manifest), "--out", str(out), "--grid", "quick", "--augment"]
    assert main([*train, *common]) == 0
    model = load_model(out)
    assert augmentations_from_meta(model.meta) == DEFAULT_AUGMENTATIONS
    assert model.meta["augmentation"]["rows"] == [len(rows)] * len(DEFAULT_AUGMENTATIONS)
    report = tmp_path / "metrics.json"
    evaluate = ["evaluate", str(manifest), "--model", str(out), "--mode", "fixed"]
    assert main([*evaluate, *common, "--json", str(report)]) == 0
    capsys.readouterr()
    result = json.loads(report.read_text())
    assert result["augmentation"] == [aug.name for aug in DEFAULT_AUGMENTATIONS]
    assert np.isfinite(result["metrics"]["model"]["mean_rmse"])


def test_predict_xml_outputs(ravdess: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """`--xml emotionml` prints a big6 EmotionML document that decodes; `--xml tags` the
    paper's tag per sentence."""
    path = str(ravdess / "Actor_01" / "03-01-08-02-01-01-01.flac")
    assert main(["predict", "--xml", "emotionml", path]) == 0
    doc = EmotionMLDocument.decode(capsys.readouterr().out.strip().encode())
    assert len(doc.sentences) >= 1
    assert main(["predict", "--xml", "tags", path]) == 0
    assert '<emotion sent="1" happy="' in capsys.readouterr().out


#: Six actors, three men and three women, each in a different emotion.
SHIFTED_VOICES = (
    "Actor_01/03-01-01-01-01-01-01.flac",
    "Actor_02/03-01-05-01-02-01-02.flac",
    "Actor_07/03-01-03-02-01-02-07.flac",
    "Actor_12/03-01-04-01-02-02-12.flac",
    "Actor_15/03-01-02-01-01-01-15.flac",
    "Actor_20/03-01-06-02-02-01-20.flac",
)


def test_augmented_copies_shift_the_voice(ravdess: Path) -> None:
    """On real speech: Change gender copies (formants and pitch x1.1 / x0.9) move the spectral
    centroid of every file by about 10 % and keep its duration; the speed x1.1 copy is about
    1/1.1 as long and 10 % higher. F0 and voiced-frame F3 move the same way in the median over
    the files (per file they do not always: an octave error, or the tracker taking F4 for F3)."""
    from predictor.augment import Augmentation
    from predictor.corpus import file_features
    from predictor.features import EXTENDED_FEATURES

    col = {name: i for i, name in enumerate(EXTENDED_FEATURES)}
    copies = {
        "up": Augmentation("gender", 1.1, 1.1),
        "down": Augmentation("gender", 0.9, 0.9),
        "speed": Augmentation("speed", 1.1),
    }
    ratios: dict[str, list[dict[str, float]]] = {name: [] for name in copies}
    for file in SHIFTED_VOICES:
        original = file_features(ravdess / file, "extended")
        for name, aug in copies.items():
            row = file_features(ravdess / file, "extended", aug)
            assert np.isfinite(row).all()
            ratios[name].append({k: float(row[i] / original[i]) for k, i in col.items()})

    def each(name: str, feature: str) -> list[float]:
        return [r[feature] for r in ratios[name]]

    def median(name: str, feature: str) -> float:
        return float(np.median(each(name, feature)))

    assert max(each("down", "spectral_centroid_hz")) < 0.93
    assert min(each("up", "spectral_centroid_hz")) > 1.03
    assert min(each("speed", "spectral_centroid_hz")) > 1.07
    for name, factor in (("up", 1.1), ("down", 0.9), ("speed", 1.1)):
        assert median(name, "f0_mean_hz") == pytest.approx(factor, abs=0.03)
    assert median("down", "f3_voiced_mean_hz") < 0.99
    assert median("up", "f3_voiced_mean_hz") > 1.01
    assert median("speed", "f3_voiced_mean_hz") > 1.01
    for name in ("up", "down"):
        assert each(name, "duration_s") == pytest.approx([1.0] * len(SHIFTED_VOICES), abs=0.04)
    assert each("speed", "duration_s") == pytest.approx([1 / 1.1] * len(SHIFTED_VOICES), abs=0.03)


def test_gender_copies_are_reproducible(ravdess: Path) -> None:
    """The same file gives the same Change gender copy every time, though Praat's overlap-add
    draws random numbers (models trained with copies can be rebuilt exactly)."""
    from predictor.audio import read_audio
    from predictor.augment import change_gender

    audio = read_audio(ravdess / SHIFTED_VOICES[0])
    first = change_gender(audio.samples, audio.sample_rate, 0.9, 0.9)
    again = change_gender(audio.samples, audio.sample_rate, 0.9, 0.9)
    np.testing.assert_array_equal(again, first)
    other = change_gender(audio.samples, audio.sample_rate, 0.9, 0.92)
    assert not np.array_equal(other[: len(first)], first[: len(other)])
