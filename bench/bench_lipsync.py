"""Lip-sync benchmark: viseme accuracy on held-out synthetic speech, RAVDESS order, cost.

Held-out speech: the first N texts of the viseme model's held-out set (words never in a training
text) spoken by its held-out voices (espeak-ng variants, Festival ked, Flite awb), each clean and
as one augmented copy (voice shift, room, noise, level), synthesized now with the phone timing
the synthesizers report (:mod:`predictor.visemes_corpus`; needs its Debian packages). Every
system runs on the same samples:

- ours: :func:`predictor.visemes.viseme_track` (the shipped model, whole-file call);
- majority class: the most frequent mouth class of the scored frames, every frame;
- envelope-only mouth: what the engine's ``envelope`` mouth shows, silence where the opening
  (:func:`agent_bridge.animation.mouth.envelope_opening`, the engine's default floor and range)
  is under 0.15, open above;
- pylipsync 0.2.1 (PyPI, MIT; ``pip install -c constraints.txt -e ".[bench]"`` brings librosa,
  then ``pip install --no-deps pylipsync==0.2.1``: it declares numpy<2.4, emomorph pins 2.4):
  ``PhonemeAnalyzer`` defaults at 100 fps,
  its top phoneme mapped aa -> open, ee/ih -> spread, oh/ou -> rounded, silence (or all
  targets 0) -> silence; it has no closed shape.

Scores (:mod:`predictor.visemes_metrics`): 7-class frame accuracy with frames within 20 ms of a
phone boundary not scored, balanced accuracy, bilabial closures caught. RAVDESS (when the data is
there): share of files whose track shows the sentence's mouth-class anchors in order, and share
with the lips closed. Cost: CPU time per audio second of the track (one thread), the first
frame's latency on a stream fed 10 ms chunks, streamed against whole.
"""

from __future__ import annotations

import csv
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from agent_bridge.animation.mouth import envelope_opening
from bench.common import RAVDESS as DATA
from predictor.audio import ANALYSIS_RATE, read_audio
from predictor.envelope import voice_envelope_db
from predictor.visemes import (
    DEFAULT_MODEL,
    HOP,
    LOOKAHEAD_S,
    MOUTH_CLASSES,
    VisemeStream,
    load_default_viseme_model,
    viseme_track,
)
from predictor.visemes_corpus import TEST_VOICES, augment, frame_labels, make_texts, synthesize
from predictor.visemes_corpus import to_visemes as phones_to_visemes
from predictor.visemes_metrics import (
    SENTENCE_ANCHORS,
    Score,
    anchors_in_order,
    closes_in_by,
    closures,
    score_classes,
    score_track,
)
from predictor.visemes_train import (
    SEED_AUGMENT_TEST,
    SEED_SYNTH_TEST,
    SEED_TEXTS_TEST,
    voice_rotation,
)

TITLE = "Lip-sync: visemes from audio"
ROOT = Path(__file__).resolve().parents[1]
OPEN, SPREAD, ROUNDED, SILENCE = (
    MOUTH_CLASSES.index(c) for c in ("open", "spread", "rounded", "silence")
)
PYLIPSYNC_CLASS = {"aa": OPEN, "ee": SPREAD, "ih": SPREAD, "oh": ROUNDED, "ou": ROUNDED}


def _cpu(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.process_time()
    out = fn()
    return time.process_time() - t0, out


def _envelope_classes(samples: np.ndarray, n: int) -> np.ndarray:
    env = voice_envelope_db(samples, ANALYSIS_RATE)
    opening = np.asarray(envelope_opening(list(env), -70.0, 30.0))
    cls = np.where(opening >= 0.15, OPEN, SILENCE)
    return np.pad(cls, (0, max(0, n - len(cls))), constant_values=SILENCE)[:n]


def _pylipsync_classes(analyzer: Any, samples: np.ndarray, n: int) -> np.ndarray:
    segs = analyzer.extract_phoneme_segments(samples.astype(np.float32), ANALYSIS_RATE, fps=100)
    out = np.full(n, SILENCE)
    for i, seg in enumerate(segs[:n]):
        top = max(seg.phonemes, key=lambda p: p.target)
        if top.target > 0:
            out[i] = PYLIPSYNC_CLASS.get(top.name, SILENCE)
    return out


def _held_out(n_texts: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray, str, bool]]:
    """(samples, labels, boundary distance, voice, augmented) of the first ``n_texts``."""
    texts = make_texts(n_texts, SEED_TEXTS_TEST, True)
    rng = np.random.default_rng(SEED_AUGMENT_TEST)
    out = []
    for utt in synthesize(voice_rotation(TEST_VOICES), texts, SEED_SYNTH_TEST):
        aug_x, aug_phones, _ = augment(utt, rng)
        for x, phones, is_aug in ((utt.samples, utt.phones, False), (aug_x, aug_phones, True)):
            n = -(-len(x) // HOP)
            labels, dist = frame_labels(phones_to_visemes(phones), n)
            out.append((x, labels, dist, utt.voice.name, is_aug))
    return out


def _ravdess(model: Any, limit: int | None) -> dict[str, Any] | None:
    labels = DATA / "labels.csv"
    if not labels.exists():
        return None
    with labels.open() as f:
        rows = list(csv.DictReader(f))
    if limit:
        rows = rows[:: max(1, len(rows) // limit)][:limit]
    right = {s: [0, 0] for s in SENTENCE_ANCHORS}
    closed_files, one_closure, in_by, secs, cpu = 0, 0, 0, 0.0, 0.0
    for row in rows:
        x = read_audio(DATA / row["path"]).samples
        c, w = _cpu(lambda x=x: viseme_track(x, model))
        cpu += c
        secs += len(x) / ANALYSIS_RATE
        s = row["statement"]
        right[s][0] += anchors_in_order(w, SENTENCE_ANCHORS[s])
        right[s][1] += 1
        shut = closures(w)
        closed_files += bool(shut)
        one_closure += len(shut) == 1
        in_by += closes_in_by(w, voice_envelope_db(x, ANALYSIS_RATE))
    return {
        "files": len(rows),
        "right": right,
        "closed": closed_files,
        "one": one_closure,
        "in_by": in_by,
        "rtf": cpu / secs,
    }


def run(quick: bool) -> str:
    n_texts = 6 if quick else 30
    model = load_default_viseme_model()
    with threadpool_limits(1):
        data = _held_out(n_texts)
        from pylipsync import PhonemeAnalyzer

        analyzer = PhonemeAnalyzer()
        systems = ("ours", "majority class", "envelope-only mouth", "pylipsync 0.2.1")
        scores = {(s, a): Score.empty() for s in systems for a in (False, True)}
        cost = {"ours": 0.0, "pylipsync 0.2.1": 0.0}
        secs = 0.0
        tracks = []
        for x, labels, dist, _voice, is_aug in data:
            c, w = _cpu(lambda x=x: viseme_track(x, model))
            cost["ours"] += c
            secs += len(x) / ANALYSIS_RATE
            tracks.append(w)
            scores["ours", is_aug].add(score_track(w, labels, dist))
            n = len(labels)
            scores["envelope-only mouth", is_aug].add(
                score_classes(_envelope_classes(x, n), labels, dist)
            )
            c, p = _cpu(lambda x=x, n=n: _pylipsync_classes(analyzer, x, n))
            cost["pylipsync 0.2.1"] += c
            scores["pylipsync 0.2.1", is_aug].add(score_classes(p, labels, dist))
        # Majority class: the commonest true class of the scored frames, on every frame.
        total = Score.empty()
        for a in (False, True):
            total.add(scores["ours", a])
        majority = int(np.argmax(total.confusion.sum(axis=1)))
        for _x, labels, dist, _voice, is_aug in data:
            scores["majority class", is_aug].add(
                score_classes(np.full(len(labels), majority), labels, dist)
            )
        # Stream against whole, and the first frame's latency, on the longest utterance.
        longest = max(range(len(data)), key=lambda k: len(data[k][0]))
        x = data[longest][0]
        chunks = [HOP] * (len(x) // HOP)
        streamed = viseme_track(x, model, chunks=chunks)
        diff = float(np.max(np.abs(streamed - tracks[longest])))
        latencies = []
        for _ in range(20):
            stream = VisemeStream(model)
            pos = 0
            while True:
                t0 = time.perf_counter()
                out = stream.feed(x[pos : pos + HOP])
                dt = time.perf_counter() - t0
                pos += HOP
                if len(out):
                    latencies.append(dt)
                    first_audio = pos / ANALYSIS_RATE
                    break
        ravdess = _ravdess(model, 24 if quick else 240)

    def row(name: str, s: Score) -> str:
        return (
            f"| {name} | {s.accuracy:.3f} | {s.balanced_accuracy:.3f} | "
            f"{s.closure_rate:.2f} ({s.closures_caught}/{s.closures}) |"
        )

    frames = {a: int(scores["ours", a].confusion.sum()) for a in (False, True)}
    lines = [
        f"Held-out synthetic speech: {n_texts} texts of held-out words, spoken by the held-out "
        f"voices ({', '.join(v.name for v in TEST_VOICES)}), each clean and as one augmented "
        f"copy: {len(data)} utterances, {secs:.0f} s, {frames[False]} + {frames[True]} scored "
        "frames (frames within 20 ms of a phone boundary not scored). Model "
        f"`{model.id}` ({DEFAULT_MODEL.with_suffix('.npz').stat().st_size // 1024} KiB). "
        f"Majority class: {MOUTH_CLASSES[majority]}.",
        "",
        "| system | clean: 7-class accuracy | balanced accuracy | bilabial closures caught |",
        "| --- | --- | --- | --- |",
        *(row(s, scores[s, False]) for s in systems),
        "",
        "| system | augmented: 7-class accuracy | balanced accuracy | bilabial closures caught |",
        "| --- | --- | --- | --- |",
        *(row(s, scores[s, True]) for s in systems),
        "",
        "Per-class recall of ours (clean / augmented): "
        + ", ".join(
            f"{c} {scores['ours', False].recalls()[c]:.2f} / "
            f"{scores['ours', True].recalls()[c]:.2f}"
            for c in MOUTH_CLASSES
        )
        + ".",
        "",
        f"Cost, CPU time per audio second on one thread: ours {cost['ours'] / secs:.4f}, "
        f"pylipsync {cost['pylipsync 0.2.1'] / secs:.3f}. A stream fed 10 ms chunks gives its "
        f"first frame once {first_audio * 1e3:.1f} ms of audio have arrived (lookahead "
        f"{LOOKAHEAD_S * 1e3:.1f} ms after the frame's centre, plus the chunk's own 10 ms), "
        f"computed in {statistics.median(latencies) * 1e3:.2f} ms (median of 20); streamed "
        f"in 10 ms chunks against whole: largest weight difference {diff:.1e}. Load average "
        f"at the end {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (CPU times inflate "
        "under load).",
    ]
    if ravdess is None:
        lines += ["", "RAVDESS not measured: the data is not in ../shared/data/ravdess."]
    else:
        parts = [
            f'"{s}" {r[0]}/{r[1]} ({r[0] / max(r[1], 1):.0%})' for s, r in ravdess["right"].items()
        ]
        lines += [
            "",
            f"RAVDESS (human speech, {ravdess['files']} files: every {1440 // ravdess['files']}th "
            "of the 1440, so all 24 actors and emotions; "
            "no training data): the mouth-class anchors of the sentence shown in order "
            "(spread, open, spread, closed, open, rounded for the first; open, spread, closed, "
            f"open, rounded for the second): {'; '.join(parts)}. Lips closed somewhere (the "
            f"only bilabial is the b of 'by'): {ravdess['closed']}/{ravdess['files']} files; "
            f"closed where 'by' is (a closure's middle at 45-80 % of the sounding span): "
            f"{ravdess['in_by']}/{ravdess['files']}; exactly one closure in the file (no false "
            f"closure on another stop): {ravdess['one']}/{ravdess['files']}. CPU per audio second "
            f"{ravdess['rtf']:.4f}.",
        ]
    return "\n".join(lines)
