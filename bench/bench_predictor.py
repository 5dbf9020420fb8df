"""Predictor benchmark: accuracy on unseen speakers of two corpora, feature speed, prediction
time, openSMILE.

Accuracy (:mod:`predictor.crossval`): RAVDESS actors 1-20 and nEMO's six speakers (every file,
with RAVDESS's copies and nEMO's row weight of :mod:`predictor.build_default`), nested
cross-validation with corpus folds by speaker (outer 5, inner 4), and leave-one-corpus-out both
ways, in one run. Systems: the paper's method (33 Praat features, RBF SVR, no normalisation, one
candidate), the shipped recipe trained on RAVDESS alone (the same RAVDESS test folds), the shipped
recipe on both corpora (adapted online / not adapted, before and after calibration), and the mean
predictor. Per emotion and corpus:
Pearson r, RMSE and calibration error (:func:`predictor.calibration.calibration_error`); and how
the confidence ranks sentences.

Speed: one process, BLAS limited to one thread, RAVDESS files at 16 kHz; real-time factor = time to
decode nothing (samples already in memory), segment, analyse and build features / audio seconds.
openSMILE's eGeMAPSv02 functionals (the `opensmile` package, a benchmark peer only, installed with
the `bench` extra) run on the same samples in the same run.
"""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from predictor import extract_samples, load_default_model, predict
from predictor.audio import read_audio
from predictor.build_default import DEFAULT_RECIPE, load_rows
from predictor.crossval import Recipe, across_corpora, nested
from schemas import EMOTIONS

TITLE = "Predictor: emotion magnitudes from speech"
ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("EMOMORPH_DATA", ROOT.parent / "shared" / "data"))
DATA = SHARED / "ravdess"
CACHE = ROOT / ".cache"
#: The paper's method: its 33 features, no normalisation, no weighting, one RBF SVR per emotion
#: (gamma 1/33, scikit-learn's "scale" on standardised features).
PAPER_RECIPE = Recipe(
    "paper",
    grid={"C": (1.0,), "gamma": (1 / 33,), "epsilon": (0.1,)},
    adapt=False,
    weighting="none",
    copies=False,
    columns=tuple(range(33)),
)
#: Systems of the tables: label, the report entry it reads.
SYSTEMS = (
    ("shipped recipe, both corpora, adapted online, calibrated (shipped)", "adapted_calibrated"),
    ("shipped recipe, both corpora, adapted online, uncalibrated", "adapted"),
    ("shipped recipe, both corpora, no adaptation, calibrated", "plain_calibrated"),
    ("shipped recipe, both corpora, no adaptation, uncalibrated", "plain"),
)


def _cell(m: dict[str, Any], e: str) -> str:
    return f"{m['r'][e]:.3f} / {m['rmse'][e]:.3f} / {m['ece'][e]:.3f}"


def _line(name: str, m: dict[str, Any]) -> str:
    cells = " | ".join(_cell(m, e) for e in EMOTIONS)
    return f"| {name} | {cells} | {m['mean_r']:.3f} | {m['mean_rmse']:.3f} | {m['mean_ece']:.3f} |"


def _head() -> list[str]:
    return [
        "| system | " + " | ".join(EMOTIONS) + " | mean r | mean RMSE | mean cal. error |",
        "|" + " --- |" * (len(EMOTIONS) + 4),
    ]


def accuracy(quick: bool) -> tuple[str, dict[str, Any]]:
    """The accuracy tables (Markdown) and every figure (JSON)."""
    _, rows = load_rows(SHARED, CACHE)
    recipe = DEFAULT_RECIPE
    if quick:
        recipe = Recipe(**{**recipe.__dict__, "grid": {k: v[:1] for k, v in recipe.grid.items()}})
    t0 = time.perf_counter()
    c0 = time.process_time()
    both = nested(rows, recipe).report()
    paper = nested(rows, PAPER_RECIPE).report()
    corp = [c == "ravdess" for c in rows.corpora]
    ravdess_only = nested(rows.take(np.flatnonzero(corp)), recipe).report()
    loco = {
        "ravdess->nemo": across_corpora(rows, recipe, "ravdess", "nemo").report()["nemo"],
        "nemo->ravdess": across_corpora(rows, recipe, "nemo", "ravdess").report()["ravdess"],
    }
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    figures = {"both": both, "paper": paper, "ravdess_only": ravdess_only, "loco": loco}
    lines: list[str] = []
    for corpus, title in (
        ("ravdess", "RAVDESS actors unseen"),
        ("nemo", "nEMO speakers unseen"),
        ("all", "both corpora pooled"),
    ):
        entry = both[corpus]
        lines += [f"#### {title} ({entry['files']} files)", "", *_head()]
        lines += [_line(name, entry[key]) for name, key in SYSTEMS]
        if corpus == "ravdess":
            lines.append(
                _line(
                    "shipped recipe, RAVDESS alone, adapted online, calibrated",
                    ravdess_only["ravdess"]["adapted_calibrated"],
                )
            )
            lines.append(
                _line(
                    "shipped recipe, RAVDESS alone, adapted online, uncalibrated",
                    ravdess_only["ravdess"]["adapted"],
                )
            )
        lines.append(_line("paper's method (33 features, no adaptation)", paper[corpus]["plain"]))
        lines.append(_line("mean predictor", entry["mean_predictor"]))
        c = entry["confidence"]
        lines += [
            "",
            f"Confidence: mean {c['mean_confidence']:.3f} against an observed "
            f"{c['rate_all_within_tolerance']:.3f} of sentences with all five magnitudes within "
            f"0.25; Spearman with the sentence's mean absolute error "
            f"{c['spearman_confidence_vs_mae']:.3f}; that error in the lowest / middle / highest "
            "third of confidence "
            + " / ".join(f"{v:.3f}" for v in c["mae_by_confidence_third"])
            + ", all-within-0.25 rate "
            + " / ".join(f"{v:.3f}" for v in c["right_rate_by_confidence_third"])
            + ".",
            "",
        ]
    lines += ["#### Leave one corpus out (train on one, test on the other)", "", *_head()]
    for direction, entry in loco.items():
        lines.append(_line(f"{direction}, adapted online, calibrated", entry["adapted_calibrated"]))
        lines.append(_line(f"{direction}, adapted online, uncalibrated", entry["adapted"]))
        lines.append(_line(f"{direction}, mean predictor", entry["mean_predictor"]))
    params = ", ".join(json.dumps(p, sort_keys=True) for p in both["fold_params"])
    grid = ", ".join(f"{k} " + "/".join(f"{v:g}" for v in vals) for k, vals in recipe.grid.items())
    intro = [
        "### Accuracy on unseen speakers (Pearson r / RMSE / calibration error per emotion)",
        "",
        f"RAVDESS actors 1-20 ({both['ravdess']['files']} files: disgust and one duplicate left "
        f"out) and nEMO's six speakers ({both['nemo']['files']} files, every one; in training "
        "weighted "
        + ", ".join(f"{c} {w:g}" for c, w in recipe.corpus_weights)
        + " against RAVDESS's 1); labels: RAVDESS normal 0.5 / strong 1.0, nEMO 1.0, neutral "
        "and calm 0. Nested CV with corpus folds by speaker: outer 5 (every outer test part holds "
        "4 RAVDESS actors and one or two nEMO speakers; the RAVDESS test folds are those of the "
        "RAVDESS-only row), inner 4, grid "
        f"{grid}; fold choices {params}. Test speakers adapted online (files in a fixed shuffled "
        "order; features and outputs, warm-up 10); 'no adaptation' is the same fold models with "
        "the population prior alone. Calibration and confidence fitted on the inner folds' "
        "out-of-fold predictions only. "
        + (
            "RAVDESS training files also as two voice-shifted copies (Praat Change gender x0.9 "
            "and x1.1), never scored. "
            if rows.copies
            else "No voice-shifted copies in this run. "
        )
        + "Leave-one-corpus-out: search, "
        "calibration and fit on one corpus, the other corpus's speakers adapted online. "
        f"{wall:.0f} s wall, {cpu:.0f} s CPU (load average {os.getloadavg()[0]:.1f} on "
        f"{os.cpu_count()} cores at the end). Calibration error: predictions in ten bins of "
        "0..1, the size-weighted mean |mean prediction - mean label| (the mean predictor has "
        "about 0 by construction: calibration error says nothing without r and RMSE beside it).",
        "",
    ]
    return "\n".join(intro + lines), figures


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
    """The Markdown section (and the accuracy figures as JSON beside it)."""
    if not (DATA / "labels.csv").exists() or not (SHARED / "nemo" / "labels.csv").exists():
        return f"RAVDESS or nEMO not found under {SHARED}; nothing measured."
    text, figures = accuracy(quick)
    out = ROOT / "docs" / "benchmarks" / "predictor_accuracy.json"
    out.write_text(json.dumps(figures, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    return "\n".join(
        [
            text,
            "",
            "All figures: [predictor_accuracy.json](predictor_accuracy.json).",
            "",
            "### Speed",
            "",
            _speed(quick),
        ]
    )
