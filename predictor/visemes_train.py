"""Build the viseme model: ``python -m predictor.visemes_train [--out BASE] [--cache DIR]``.

Reproducible from the seeds below: synthesizes the training and held-out corpora
(:mod:`predictor.visemes_corpus`; needs the Debian packages ``espeak-ng``, ``festival``,
``festvox-kallpc16k``, ``festvox-kdlpc16k``, ``festvox-us-slt-hts``, ``flite`` and
``wamerican``), computes their rows (cached in ``--cache``, never shipped), trains the
perceptron (numpy, float32, Adam), learns the smoother's transitions from the training labels,
picks the prior power on validation utterances (training voices, texts left out of training) and
scores the held-out corpus (other voices, other words). Writes ``BASE.npz`` + ``BASE.json``
(default ``predictor/data/visemes``). Run it under ``nice``: about ten minutes of one core.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import os
import platform
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.visemes import (
    CMN_GATE_DB,
    CONTEXT,
    HALF_WINDOW,
    HOP,
    N_CEPSTRA,
    PRE_EMPHASIS,
    ROW,
    VISEMES,
    WINDOW,
    build_model,
    context_index,
    forward_filter,
    frame_values,
    utterance_rows,
)
from predictor.visemes_corpus import (
    TEST_VOICES,
    TRAIN_VOICES,
    Voice,
    augment,
    frame_labels,
    make_texts,
    synthesize,
    to_visemes,
)
from predictor.visemes_metrics import Score, score_track

FloatArray = npt.NDArray[np.float64]

TRAIN_TEXTS = 900
TEST_TEXTS = 240
#: Share of training texts kept for validation (early stopping, prior power).
VALIDATION_EVERY = 12
SEED_TEXTS_TRAIN, SEED_TEXTS_TEST = 11, 12
SEED_SYNTH_TRAIN, SEED_SYNTH_TEST = 21, 22
SEED_AUGMENT_TRAIN, SEED_AUGMENT_TEST = 31, 32
SEED_MLP = 41
HIDDEN = (256, 128)
EPOCHS = 10
BATCH = 512
LEARNING_RATE = 1e-3
WEIGHT_DECAY = 1e-5
#: Voices of people (diphone and statistical voices) weigh this many espeak-ng turns.
HUMAN_VOICE_TURNS = 4

LICENSE = (
    "Trained only on speech synthesized here: espeak-ng (GPL-3.0-or-later), Festival voices "
    "kal_diphone and cmu_us_slt_arctic_hts (CMU / CSTR, free use and redistribution), Flite "
    "voices kal16, slt, rms (CMU, BSD-style), texts from sentence frames of this project and "
    "the SCOWL word list (Debian wamerican, free use). The model files hold network weights, "
    "no audio. No human recordings were used for training: the files are GPL-3.0-or-later like "
    "the code."
)


@dataclass
class Corpus:
    """Rows and labels of many utterances, concatenated."""

    rows: npt.NDArray[np.float32]
    labels: npt.NDArray[np.int64]
    distance: FloatArray
    offsets: npt.NDArray[np.int64]  # utterance k is rows offsets[k] .. offsets[k+1] - 1
    voices: list[str]
    augmented: npt.NDArray[np.bool_]
    text_index: npt.NDArray[np.int64]

    def save(self, path: Path) -> None:
        """Cache file (npz, no pickle)."""
        np.savez(
            path,
            rows=self.rows,
            labels=self.labels,
            distance=self.distance,
            offsets=self.offsets,
            voices=np.asarray(self.voices),
            augmented=self.augmented,
            text_index=self.text_index,
        )

    @classmethod
    def load(cls, path: Path) -> Corpus:
        """Read a cache file."""
        with np.load(path, allow_pickle=False) as z:
            return cls(
                z["rows"],
                z["labels"],
                z["distance"],
                z["offsets"],
                [str(v) for v in z["voices"]],
                z["augmented"],
                z["text_index"],
            )

    def context(self, utterances: Sequence[int]) -> npt.NDArray[np.int64]:
        """Global row numbers read by every frame of the given utterances."""
        parts = []
        for k in utterances:
            a, b = int(self.offsets[k]), int(self.offsets[k + 1])
            parts.append(context_index(0, b - a, b - a - 1) + a)
        return np.concatenate(parts)

    def frames(self, utterances: Sequence[int]) -> npt.NDArray[np.int64]:
        """Global frame numbers of the given utterances."""
        return np.concatenate([np.arange(self.offsets[k], self.offsets[k + 1]) for k in utterances])


def voice_rotation(voices: Sequence[Voice]) -> list[Voice]:
    out = []
    for v in voices:
        out += [v] * (1 if v.engine == "espeak" else HUMAN_VOICE_TURNS)
    return out


def cmn_prior_of(samples: Sequence[FloatArray]) -> FloatArray:
    """Mean c1..c20 of the sounding frames (within the gate of each utterance's loudest)."""
    sums, count = np.zeros(N_CEPSTRA), 0
    for x in samples:
        y = np.concatenate(([x[0]], x[1:] - PRE_EMPHASIS * x[:-1]))
        n = len(y) // HOP
        idx = np.arange(n)[:, None] * HOP + np.arange(WINDOW)[None, :] - HALF_WINDOW
        frames = np.concatenate((np.zeros(HALF_WINDOW), y, np.zeros(WINDOW)))[idx + HALF_WINDOW]
        v = frame_values(frames)
        level = v[:, N_CEPSTRA + 1]
        keep = level > level.max() - CMN_GATE_DB
        sums += v[keep, 1 : N_CEPSTRA + 1].sum(axis=0)
        count += int(keep.sum())
    return sums / max(count, 1)


def build_corpus(
    voices: Sequence[Voice],
    *,
    n_texts: int,
    held_out: bool,
    seeds: tuple[int, int, int],
    cmn_prior: FloatArray | None,
    log: Any,
) -> tuple[Corpus, FloatArray]:
    """Synthesize ``n_texts`` texts (each once, by the voices in turn), each clean and as one
    augmented copy; returns the corpus and the cepstral prior (computed here if not given)."""
    texts = make_texts(n_texts, seeds[0], held_out)
    rng = np.random.default_rng(seeds[2])
    items: list[tuple[FloatArray, Any, str, bool, int]] = []
    prior = cmn_prior
    out_rows, out_labels, out_dist, offsets, names, aug, tix = [], [], [], [0], [], [], []
    text_of = {t: k for k, t in enumerate(texts)}

    def flush() -> None:
        assert prior is not None
        for x, phones, name, is_aug, k in items:
            rows = utterance_rows(x, prior)
            labels, dist = frame_labels(to_visemes(phones), len(rows))
            out_rows.append(rows.astype(np.float32))
            out_labels.append(labels)
            out_dist.append(dist)
            offsets.append(offsets[-1] + len(rows))
            names.append(name)
            aug.append(is_aug)
            tix.append(k)
        items.clear()

    t0 = time.process_time()
    for n, utt in enumerate(synthesize(voice_rotation(voices), texts, seeds[1])):
        if len(utt.samples) < WINDOW:
            continue
        k = text_of[utt.text]
        items.append((utt.samples, utt.phones, utt.voice.name, False, k))
        x, phones, _ = augment(utt, rng)
        items.append((x, phones, utt.voice.name, True, k))
        if prior is None and n == 199:
            prior = cmn_prior_of([it[0] for it in items if not it[3]])
        if prior is not None:
            flush()
        if n % 100 == 99:
            log(f"  {n + 1} texts synthesized ({time.process_time() - t0:.0f} s CPU)")
    if prior is None:
        prior = cmn_prior_of([it[0] for it in items if not it[3]])
    flush()
    corpus = Corpus(
        np.concatenate(out_rows),
        np.concatenate(out_labels),
        np.concatenate(out_dist),
        np.asarray(offsets, np.int64),
        names,
        np.asarray(aug, bool),
        np.asarray(tix, np.int64),
    )
    return corpus, prior


# ---------------------------------------------------------------- the perceptron
@dataclass
class Mlp:
    """Weights of the two-hidden-layer perceptron (float32 while training)."""

    w: list[npt.NDArray[np.float32]]
    b: list[npt.NDArray[np.float32]]

    def forward(self, x: npt.NDArray[np.float32]) -> list[npt.NDArray[np.float32]]:
        """Activations of every layer; the last is the softmax."""
        acts = [x]
        for k in range(len(self.w)):
            z = acts[-1] @ self.w[k] + self.b[k]
            if k < len(self.w) - 1:
                acts.append(np.maximum(z, 0.0))
            else:
                z -= z.max(axis=1, keepdims=True)
                e = np.exp(z)
                acts.append(e / e.sum(axis=1, keepdims=True))
        return acts


def train_mlp(
    corpus: Corpus,
    epochs: int,
    *,
    train_utts: Sequence[int],
    val_utts: Sequence[int],
    mean: npt.NDArray[np.float32],
    scale: npt.NDArray[np.float32],
    log: Any,
) -> Mlp:
    """Adam on class-weighted cross-entropy; keeps the epoch with the best validation accuracy."""
    rng = np.random.default_rng(SEED_MLP)
    ctx = corpus.context(train_utts)
    y = corpus.labels[corpus.frames(train_utts)]
    val_ctx = corpus.context(val_utts)
    val_y = corpus.labels[corpus.frames(val_utts)]
    n_in = len(CONTEXT) * ROW
    sizes = [n_in, *HIDDEN, len(VISEMES)]
    net = Mlp(
        [
            (rng.standard_normal((a, b)) * math.sqrt(2.0 / a)).astype(np.float32)
            for a, b in itertools.pairwise(sizes)
        ],
        [np.zeros(b, np.float32) for b in sizes[1:]],
    )
    freq = np.bincount(y, minlength=len(VISEMES)).astype(np.float64) + 1.0
    cw = (freq / freq.sum()) ** -0.5
    cw = (cw / np.sum(cw * freq / freq.sum())).astype(np.float32)
    params = [*net.w, *net.b]
    m = [np.zeros_like(p) for p in params]
    v = [np.zeros_like(p) for p in params]
    step = 0
    best: tuple[float, Mlp] | None = None

    def inputs(c: npt.NDArray[np.int64]) -> npt.NDArray[np.float32]:
        return (corpus.rows[c].reshape(len(c), -1) - mean) / scale

    for epoch in range(epochs):
        t0 = time.process_time()
        order = rng.permutation(len(y))
        lr = LEARNING_RATE * (0.5 ** max(0, epoch - epochs // 2))
        loss_sum = 0.0
        for s in range(0, len(order), BATCH):
            batch = order[s : s + BATCH]
            x = inputs(ctx[batch])
            acts = net.forward(x)
            p = acts[-1]
            yb = y[batch]
            wb = cw[yb]
            loss_sum += float(-np.sum(wb * np.log(p[np.arange(len(yb)), yb] + 1e-9)))
            delta = p.copy()
            delta[np.arange(len(yb)), yb] -= 1.0
            delta *= (wb / len(yb))[:, None]
            grads_w: list[npt.NDArray[np.float32]] = []
            grads_b: list[npt.NDArray[np.float32]] = []
            for k in range(len(net.w) - 1, -1, -1):
                grads_w.insert(0, acts[k].T @ delta + WEIGHT_DECAY * net.w[k])
                grads_b.insert(0, delta.sum(axis=0))
                if k > 0:
                    delta = (delta @ net.w[k].T) * (acts[k] > 0)
            step += 1
            for i, (prm, g) in enumerate(zip(params, [*grads_w, *grads_b], strict=True)):
                m[i] = 0.9 * m[i] + 0.1 * g
                v[i] = 0.999 * v[i] + 0.001 * g * g
                mh = m[i] / (1 - 0.9**step)
                vh = v[i] / (1 - 0.999**step)
                prm[...] -= (lr * mh / (np.sqrt(vh) + 1e-8)).astype(np.float32)
        pred = np.concatenate(
            [
                np.argmax(net.forward(inputs(val_ctx[s : s + 8192]))[-1], axis=1)
                for s in range(0, len(val_ctx), 8192)
            ]
        )
        acc = float(np.mean(pred == val_y))
        log(
            f"  epoch {epoch + 1}: loss {loss_sum / len(y):.3f}, validation viseme accuracy "
            f"{acc:.3f} ({time.process_time() - t0:.0f} s CPU)"
        )
        if best is None or acc > best[0]:
            best = (acc, Mlp([w.copy() for w in net.w], [b.copy() for b in net.b]))
    assert best is not None
    return best[1]


def transitions(corpus: Corpus, utts: Sequence[int]) -> tuple[FloatArray, FloatArray]:
    """Log transition matrix (10 ms steps, add-one) and log class prior of the labels."""
    n = len(VISEMES)
    counts = np.ones((n, n))
    prior = np.ones(n)
    for k in utts:
        lab = corpus.labels[corpus.offsets[k] : corpus.offsets[k + 1]]
        np.add.at(counts, (lab[:-1], lab[1:]), 1)
        prior += np.bincount(lab, minlength=n)
    trans = counts / counts.sum(axis=1, keepdims=True)
    return np.log(trans), np.log(prior / prior.sum())


def score_corpus(corpus: Corpus, utts: Sequence[int], model: Any, smooth: bool = True) -> Score:
    """Score the model's tracks on the given utterances (whole-utterance computation)."""
    a = model.arrays
    trans = np.exp(a["log_transition"])
    scale = np.exp(-model.prior_power * a["log_prior"])
    total = Score.empty()
    for k in utts:
        lo, hi = int(corpus.offsets[k]), int(corpus.offsets[k + 1])
        rows = corpus.rows[lo:hi].astype(np.float64)
        idx = context_index(0, hi - lo, hi - lo - 1)
        post = model.posteriors(rows[idx].reshape(hi - lo, -1))
        if smooth:
            mix = model.smoother_mix
            w = mix * post + (1.0 - mix) * forward_filter(post, trans, scale)[0]
        else:
            w = post
        total.add(score_track(w, corpus.labels[lo:hi], corpus.distance[lo:hi]))
    return total


def pick_smoother(
    arrays: dict[str, Any], meta: dict[str, Any], train: Corpus, val_utts: list[int], log: Any
) -> dict[str, float]:
    """Prior power and mix with the best validation 7-class accuracy (clean and augmented
    utterances alike)."""
    best: tuple[float, dict[str, float]] = (-1.0, {})
    for power in (0.0, 0.25, 0.5, 0.75, 1.0):
        for mix in (0.0, 0.25, 0.5, 0.75, 1.0):
            params = {"prior_power": power, "smoother_mix": mix}
            model = build_model(arrays, dict(meta, **params))
            acc = score_corpus(train, val_utts, model).accuracy
            log(f"  prior power {power}, mix {mix}: validation accuracy (7 classes) {acc:.4f}")
            if acc > best[0]:
                best = (acc, params)
    return best[1]


def figures(score: Score) -> dict[str, float]:
    """The JSON figures of one score."""
    return {
        "accuracy7": round(score.accuracy, 4),
        "balanced_accuracy7": round(score.balanced_accuracy, 4),
        "closures": score.closures,
        "closures_caught": round(score.closure_rate, 4),
    }


def main(argv: Sequence[str] | None = None) -> int:
    """Build, evaluate and write the model."""
    parser = argparse.ArgumentParser(prog="python -m predictor.visemes_train")
    parser.add_argument("--out", default=str(Path(__file__).with_name("data") / "visemes"))
    parser.add_argument("--cache", default=".cache/visemes")
    parser.add_argument("--train-texts", type=int, default=TRAIN_TEXTS)
    parser.add_argument("--test-texts", type=int, default=TEST_TEXTS)
    parser.add_argument("--epochs", type=int, default=EPOCHS)
    parser.add_argument(
        "--from-model",
        metavar="BASE",
        help="take the network of this model (same corpora) and redo only the smoother's "
        "choice and the evaluation",
    )
    args = parser.parse_args(argv)
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)

    def log(msg: str) -> None:
        print(msg, file=sys.stderr, flush=True)  # noqa: T201 - a command-line tool's progress

    tag = f"{args.train_texts}-{args.test_texts}"
    train_path, test_path = cache / f"train-{tag}.npz", cache / f"test-{tag}.npz"
    prior_path = cache / f"prior-{tag}.npy"
    if train_path.exists() and test_path.exists() and prior_path.exists():
        train, test = Corpus.load(train_path), Corpus.load(test_path)
        prior = np.load(prior_path, allow_pickle=False)
        log(f"corpora from {cache}")
    else:
        log("synthesizing the training corpus")
        train, prior = build_corpus(
            TRAIN_VOICES,
            n_texts=args.train_texts,
            held_out=False,
            seeds=(SEED_TEXTS_TRAIN, SEED_SYNTH_TRAIN, SEED_AUGMENT_TRAIN),
            cmn_prior=None,
            log=log,
        )
        log("synthesizing the held-out corpus")
        test, _ = build_corpus(
            TEST_VOICES,
            n_texts=args.test_texts,
            held_out=True,
            seeds=(SEED_TEXTS_TEST, SEED_SYNTH_TEST, SEED_AUGMENT_TEST),
            cmn_prior=prior,
            log=log,
        )
        train.save(train_path)
        test.save(test_path)
        np.save(prior_path, prior)
    n_utt = len(train.offsets) - 1
    val_utts = [k for k in range(n_utt) if train.text_index[k] % VALIDATION_EVERY == 0]
    fit_utts = [k for k in range(n_utt) if train.text_index[k] % VALIDATION_EVERY != 0]
    log(
        f"training frames {len(train.labels)} ({len(fit_utts)} utterances fit, "
        f"{len(val_utts)} validation); held-out frames {len(test.labels)}"
    )
    rows = train.rows[train.frames(fit_utts)].astype(np.float64)
    row_mean, row_sd = rows.mean(axis=0), rows.std(axis=0) + 1e-6
    mean = np.tile(row_mean, len(CONTEXT)).astype(np.float32)
    scale = np.tile(row_sd, len(CONTEXT)).astype(np.float32)
    t0 = time.process_time()
    if args.from_model:
        from predictor.visemes import load_viseme_model

        done = load_viseme_model(args.from_model)
        d = done.arrays
        net = Mlp(
            [d[k].astype(np.float32) for k in ("w1", "w2", "w3")],
            [d[k].astype(np.float32) for k in ("b1", "b2", "b3")],
        )
        mean, scale = d["input_mean"].astype(np.float32), d["input_scale"].astype(np.float32)
        train_cpu = float(done.meta["training"]["train_cpu_s"])
    else:
        net = train_mlp(
            train,
            args.epochs,
            train_utts=fit_utts,
            val_utts=val_utts,
            mean=mean,
            scale=scale,
            log=log,
        )
        train_cpu = time.process_time() - t0
    log_t, log_p = transitions(train, fit_utts)
    arrays = {
        "cmn_prior": prior,
        "input_mean": mean.astype(np.float64),
        "input_scale": scale.astype(np.float64),
        "w1": net.w[0],
        "b1": net.b[0],
        "w2": net.w[1],
        "b2": net.b[1],
        "w3": net.w[2],
        "b3": net.b[2],
        "log_transition": log_t,
        "log_prior": log_p,
    }
    meta: dict[str, Any] = {"hidden": list(HIDDEN)}
    meta.update(pick_smoother(arrays, meta, train, val_utts, log))
    model = build_model(arrays, meta)
    test_utts = list(range(len(test.offsets) - 1))
    clean = [k for k in test_utts if not test.augmented[k]]
    noisy = [k for k in test_utts if test.augmented[k]]
    metrics: dict[str, Any] = {
        "held_out_clean": figures(score_corpus(test, clean, model)),
        "held_out_augmented": figures(score_corpus(test, noisy, model)),
        "held_out_clean_unsmoothed": figures(score_corpus(test, clean, model, smooth=False)),
        "validation": figures(score_corpus(train, val_utts, model)),
        "per_voice_clean": {
            v: figures(score_corpus(test, [k for k in clean if test.voices[k] == v], model))
            for v in sorted(set(test.voices))
        },
    }
    meta.update(
        training={
            "train_voices": [v.name for v in TRAIN_VOICES],
            "held_out_voices": [v.name for v in TEST_VOICES],
            "train_texts": args.train_texts,
            "held_out_texts": args.test_texts,
            "utterances": n_utt,
            "frames": len(train.labels),
            "epochs": args.epochs,
            "train_cpu_s": round(train_cpu, 1),
            "python": platform.python_version(),
            "numpy": np.__version__,
        },
        metrics=metrics,
        license=LICENSE,
        attribution="espeak-ng, Festival (CSTR), Flite and CMU ARCTIC voices; SCOWL word list",
    )
    model = build_model(arrays, meta)
    npz, js = model.save(args.out)
    log(json.dumps(metrics, indent=1))
    log(f"wrote {npz} ({os.path.getsize(npz)} bytes) and {js}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
