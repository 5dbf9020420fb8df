"""Predictor benchmark: accuracy on unseen speakers, feature speed, prediction time, openSMILE.

Accuracy: nested speaker-grouped CV on RAVDESS actors 1-20 (outer GroupKFold 5 by actor, inner
GroupKFold 4 for the grid search), the label mapping of the data README, disgust left out. The
extended/adapted row is the recipe of the shipped model (`python -m predictor.build_default`), and
`emomorph evaluate ravdess/labels.csv` reproduces it.

Speed: one process, BLAS limited to one thread, RAVDESS files at 16 kHz; real-time factor = time to
decode nothing (samples already in memory), segment, analyse and build features / audio seconds.
openSMILE's eGeMAPSv02 functionals (the `opensmile` package, a benchmark peer only, installed with
the `bench` extra) run on the same samples in the same run.
"""

from __future__ import annotations

import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

from threadpoolctl import threadpool_limits

from predictor import extract_samples, load_default_model, predict
from predictor.audio import read_audio
from predictor.augment import DEFAULT_AUGMENTATIONS, Augmentation
from predictor.corpus import corpus_features, read_manifest
from predictor.train import DEFAULT_GRID, QUICK_GRID, AugmentedFeatures, nested_cv
from schemas import EMOTIONS

TITLE = "Predictor: emotion magnitudes from speech"
ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data")) / "ravdess"
CACHE = ROOT / ".cache"


#: Rows of the accuracy table: label, feature set, leading columns kept (None: all), speaker
#: adaptation of the features, RBF feature weighting, output adaptation, augmented training
#: copies. The last row is the recipe of the shipped model.
CV_ROWS: tuple[tuple[str, str, int | None, bool, str, bool, bool], ...] = (
    ("paper 33, no adaptation", "paper33", None, False, "none", False, False),
    ("paper 33, online speaker adaptation", "paper33", None, True, "none", False, False),
    (
        "extended first 84 (previous default), online speaker adaptation",
        "extended",
        84,
        True,
        "none",
        False,
        False,
    ),
    (
        "extended, relevance weighting, no adaptation",
        "extended",
        None,
        False,
        "relevance",
        False,
        False,
    ),
    (
        "extended, relevance weighting, online adaptation of features",
        "extended",
        None,
        True,
        "relevance",
        False,
        False,
    ),
    (
        "extended, relevance weighting, online adaptation of features and outputs "
        "(previous default)",
        "extended",
        None,
        True,
        "relevance",
        True,
        False,
    ),
    (
        "**extended, relevance weighting, features and outputs adapted online, training "
        "augmented with voice-shifted copies (shipped)**",
        "extended",
        None,
        True,
        "relevance",
        True,
        True,
    ),
)


def _cv_rows(quick: bool) -> tuple[list[tuple[str, dict[str, object]]], dict[str, object]]:
    manifest = read_manifest(DATA / "labels.csv")
    grid = QUICK_GRID if quick else DEFAULT_GRID
    rows: list[tuple[str, dict[str, object]]] = []
    baseline: dict[str, object] = {}
    for label, feature_set, columns, adapt, weighting, outputs, augmented in CV_ROWS:
        x = corpus_features(manifest, feature_set, cache_dir=CACHE)
        copies: list[AugmentedFeatures] = []
        if augmented:
            copies = [
                (aug, corpus_features(manifest, feature_set, cache_dir=CACHE, augmentation=aug))
                for aug in DEFAULT_AUGMENTATIONS
            ]
        if columns is not None:
            x = x[:, :columns]
            copies = [(aug, c[:, :columns]) for aug, c in copies]
        cv = nested_cv(
            x,
            manifest.targets,
            manifest.speakers,
            adapt=adapt,
            grid=grid,
            weighting=weighting,
            adapt_outputs=outputs,
            augmented=copies,
        )
        rows.append((label, cv.model.to_json()))
        baseline = cv.baseline.to_json()
    return rows, baseline


def _describe(aug: Augmentation) -> str:
    if aug.kind == "speed":
        return f"speed x{aug.factor:g}"
    return f"Praat Change gender (formants x{aug.factor:g}, pitch median x{aug.pitch_factor:g})"


def _cv_table(rows: list[tuple[str, dict[str, object]]], baseline: dict[str, object]) -> str:
    head = "| system | " + " | ".join(EMOTIONS) + " | mean r | mean RMSE |"
    lines = [head, "|" + " --- |" * (len(EMOTIONS) + 3)]
    for name, m in [*rows, ("mean predictor (baseline)", baseline)]:
        r, rmse = m["r"], m["rmse"]
        assert isinstance(r, dict)
        assert isinstance(rmse, dict)
        cells = " | ".join(f"{r[e]:.3f} / {rmse[e]:.3f}" for e in EMOTIONS)
        lines.append(f"| {name} | {cells} | {m['mean_r']:.3f} | {m['mean_rmse']:.3f} |")
    return "\n".join(lines)


def _timed(fn: Callable[[], object]) -> tuple[float, float]:
    """CPU seconds of this process and wall seconds of one call of ``fn``."""
    c0, w0 = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c0, time.perf_counter() - w0


def _speed(quick: bool) -> str:
    files = sorted(DATA.glob("Actor_*/*.flac"))[:: (60 if quick else 20)]
    audios = [read_audio(f) for f in files]
    seconds = sum(a.duration for a in audios)
    cpu: dict[str, float] = {}
    wall: dict[str, float] = {}
    smile_note = ""
    with threadpool_limits(1):
        extract_samples(audios[0].samples, 16_000)  # warm imports
        for feature_set in ("paper33", "extended"):

            def run_set(fs: str = feature_set) -> None:
                for a in audios:
                    extract_samples(a.samples, a.sample_rate, feature_set=fs)

            c, w = _timed(run_set)
            cpu[feature_set], wall[feature_set] = c / seconds, w / seconds
        try:
            import opensmile

            smile = opensmile.Smile(
                feature_set=opensmile.FeatureSet.eGeMAPSv02,
                feature_level=opensmile.FeatureLevel.Functionals,
            )
            smile.process_signal(audios[0].samples, 16_000)

            def run_smile() -> None:
                for a in audios:
                    smile.process_signal(a.samples, a.sample_rate)

            c, w = _timed(run_smile)
            cpu["egemaps"], wall["egemaps"] = c / seconds, w / seconds
        except ImportError as exc:
            smile_note = f"openSMILE not measured: {exc} (install the `bench` extra)."
        model = load_default_model()
        ex = extract_samples(audios[0].samples, 16_000)
        n_sent = max(len(ex.spans), 1)
        predict(ex, agent="a", utterance="u", model=model)
        per_call = []
        for _ in range(5):

            def run_predict() -> None:
                for _ in range(200):
                    predict(ex, agent="a", utterance="u", model=model)

            per_call.append(_timed(run_predict)[0] / 200 / n_sent)
        per_sentence_ms = statistics.median(per_call) * 1e3
        rows = ex.features[:1]

        def run_kernel() -> None:
            for _ in range(2000):
                model.predict_features(rows)

        kernel_ms = _timed(run_kernel)[0] / 2000 * 1e3
    n_ext = len(load_default_model().feature_names)
    names = {
        "paper33": "paper 33 (Praat)",
        "extended": f"extended {n_ext} (Praat + numpy)",
        "egemaps": "openSMILE eGeMAPSv02 functionals (peer)",
    }
    lines = [
        f"{len(files)} RAVDESS files (every 20th), {seconds:.0f} s of audio, 16 kHz, one process, "
        f"BLAS limited to 1 thread; samples already decoded. CPU = process CPU time (the cost on "
        f"one core, robust to other load on the machine); wall = elapsed time on a shared machine "
        f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores at the end).",
        "",
        "| extraction | real-time factor (CPU) | real-time factor (wall) |",
        "| --- | --- | --- |",
    ]
    lines += [f"| {names[k]} | {cpu[k]:.4f} | {wall[k]:.4f} |" for k in cpu]
    if "egemaps" in cpu:
        lines += [
            "",
            f"Ratio to openSMILE (CPU time): paper 33 {cpu['paper33'] / cpu['egemaps']:.2f}, "
            f"extended {cpu['extended'] / cpu['egemaps']:.2f} (below 1 = faster than openSMILE).",
        ]
    else:
        lines += ["", smile_note]
    lines += [
        "",
        f"Prediction (`predictor.predict`, five emotions, default model with "
        f"{len(model.arrays['support_vectors'])} support vectors, Analysis built), CPU time: "
        f"{per_sentence_ms:.3f} ms per sentence; the kernel product alone "
        f"{kernel_ms:.3f} ms per sentence.",
    ]
    return "\n".join(lines)


def run(quick: bool) -> str:
    """The Markdown section."""
    if not (DATA / "labels.csv").exists():
        return f"RAVDESS not found at {DATA}; nothing measured."
    t0 = time.perf_counter()
    rows, baseline = _cv_rows(quick)
    cv_s = time.perf_counter() - t0
    grid = (
        "one-candidate grid (--quick)"
        if quick
        else "full grid (C "
        + "/".join(f"{v:g}" for v in DEFAULT_GRID["C"])
        + ", gamma "
        + "/".join(f"{v:g}" for v in DEFAULT_GRID["gamma"])
        + ", epsilon "
        + "/".join(f"{v:g}" for v in DEFAULT_GRID["epsilon"])
        + ")"
    )
    return "\n".join(
        [
            "### Accuracy on unseen speakers (Pearson r / RMSE per emotion)",
            "",
            "RAVDESS actors 1-20, 1,039 files (disgust and one duplicate left out); "
            f"nested CV, outer GroupKFold 5 by actor, inner GroupKFold 4, {grid}; "
            f"{cv_s:.0f} s. Online adaptation: each test actor's files in a fixed "
            "shuffled order, each normalised with the running statistics of the actor's "
            "files so far (warm-up: 10 pseudo-counts of the population prior); output "
            "adaptation: each prediction re-centred on the training mean by the running mean "
            "of the actor's predictions so far (same warm-up). Relevance weighting: each "
            "standardised feature scaled by its largest |Pearson r| with an emotion on the "
            "training folds. Augmented: each training actor's files also as "
            + ", ".join(_describe(aug) for aug in DEFAULT_AUGMENTATIONS)
            + " copies (labels of the source; normalised with the actor's own files; in the "
            "training folds only, never scored).",
            "",
            _cv_table(rows, baseline),
            "",
            "The baseline always predicts the training folds' mean magnitudes (its r is ~0 by "
            "construction). Paper (own corpus): r 0.66-0.78, RMSE 0.16-0.20.",
            "",
            "### Speed",
            "",
            _speed(quick),
        ]
    )
