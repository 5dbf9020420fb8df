"""Training data: manifests, the RAVDESS label mapping, and cached corpus features.

A manifest is a CSV with a ``path`` column (relative to the manifest's folder or absolute), a
``speaker`` column (``actor`` is accepted), and either one magnitude column per emotion
(``happy, sad, angry, afraid, surprised``, each 0..1) or ``emotion`` + ``intensity`` mapped as the
RAVDESS README says: the labelled emotion gets 0.5 at normal and 1.0 at strong intensity, the
others 0; neutral and calm get 0 for all five. A corpus with one acted intensity (nEMO:
``unknown``) gets :data:`UNLABELLED_MAGNITUDE` (1.0) for its labelled emotion, as the data
README's evaluation scores it; docs/PREDICTOR.md ("Label mapping") gives the measurement behind
the choice.

Several corpora: an optional ``corpus`` column names each row's corpus (default: the manifest's
folder name, e.g. ``ravdess``, ``nemo``); :func:`read_manifests` joins manifests. Speakers are
qualified by their corpus (``nemo/EB0``, ``ravdess/1``), so two corpora's actor numbers never merge.

Disgust is not one of the five emotions. It is left out of training and evaluation
(:data:`SKIPPED_EMOTIONS`), the first option the data README offers: labelling disgusted speech as
"no emotion" would teach the model that a strongly marked voice is neutral.

Each file is one sentence for training: its features are computed over the span from the start of
its first to the end of its last pause-split sentence (leading and trailing silence trimmed).
"""

from __future__ import annotations

import csv
import hashlib
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from predictor.audio import Audio, read_audio
from predictor.augment import Augmentation
from predictor.errors import PredictorError
from schemas import EMOTIONS

#: RAVDESS emotion words to our emotion names (RAVDESS says "fearful").
RAVDESS_EMOTIONS: dict[str, str | None] = {
    "neutral": None,
    "calm": None,
    "happy": "happy",
    "sad": "sad",
    "angry": "angry",
    "fearful": "afraid",
    "surprised": "surprised",
}
SKIPPED_EMOTIONS = frozenset({"disgust"})
#: Magnitude of a labelled emotion whose corpus has a single, unlabelled intensity.
UNLABELLED_MAGNITUDE = 1.0
INTENSITY_MAGNITUDE = {"normal": 0.5, "strong": 1.0, "unknown": UNLABELLED_MAGNITUDE}
#: Files with identical audio to another file in the corpus (RAVDESS README); only the first is
#: kept so a duplicate cannot sit on both sides of a fold.
KNOWN_DUPLICATES = frozenset({"Actor_07/03-01-03-01-02-02-07.flac"})


class ManifestError(PredictorError):
    """A manifest that cannot be read (missing columns, bad values)."""

    code = "bad_payload"


@dataclass(frozen=True)
class Manifest:
    """Files with speakers and target magnitudes.

    Attributes:
        paths: absolute file paths.
        speakers: speaker name per file (the CV groups), qualified by the corpus
            (``corpus/speaker``).
        targets: ``(n, 5)`` magnitudes in :data:`schemas.EMOTIONS` order.
        corpora: corpus name per file.
    """

    paths: tuple[Path, ...]
    speakers: tuple[str, ...]
    targets: npt.NDArray[np.float64]
    corpora: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not self.corpora:  # one unnamed corpus
            object.__setattr__(self, "corpora", ("corpus",) * len(self.paths))
        if not len(self.paths) == len(self.speakers) == len(self.targets) == len(self.corpora):
            raise ValueError("manifest columns of different lengths")

    def subset(self, rows: npt.NDArray[np.bool_]) -> Manifest:
        """The rows where ``rows`` is true."""
        keep = np.asarray(rows, bool).tolist()
        pick = [i for i, k in enumerate(keep) if k]
        return Manifest(
            tuple(self.paths[i] for i in pick),
            tuple(self.speakers[i] for i in pick),
            self.targets[pick],
            tuple(self.corpora[i] for i in pick),
        )


def ravdess_targets(emotion: str, intensity: str) -> npt.NDArray[np.float64] | None:
    """Five magnitudes of a RAVDESS label, or ``None`` for a skipped emotion (disgust)."""
    if emotion in SKIPPED_EMOTIONS:
        return None
    if emotion not in RAVDESS_EMOTIONS:
        raise ValueError(f"unknown emotion {emotion!r}")
    out = np.zeros(len(EMOTIONS))
    target = RAVDESS_EMOTIONS[emotion]
    if target is not None:
        out[EMOTIONS.index(target)] = INTENSITY_MAGNITUDE[intensity]
    return out


def read_manifests(paths: Iterable[str | Path]) -> Manifest:
    """Several manifests as one (rows in order; see :func:`read_manifest`).

    Raises:
        ManifestError: one of them cannot be read, or none given.
    """
    parts = [read_manifest(p) for p in paths]
    if not parts:
        raise ManifestError("", "no manifest given")
    return Manifest(
        tuple(p for m in parts for p in m.paths),
        tuple(s for m in parts for s in m.speakers),
        np.vstack([m.targets for m in parts]),
        tuple(c for m in parts for c in m.corpora),
    )


def read_manifest(path: str | Path) -> Manifest:
    """Read a manifest CSV (see the module docstring).

    Raises:
        ManifestError: unreadable, missing columns or bad values.
    """
    p = Path(path)
    try:
        with p.open(newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ManifestError(str(p), f"cannot read the manifest ({exc})") from None
    if not rows:
        raise ManifestError(str(p), "the manifest has no rows")
    cols = set(rows[0])
    speaker_col = "speaker" if "speaker" in cols else "actor" if "actor" in cols else None
    if "path" not in cols or speaker_col is None:
        raise ManifestError(str(p), "needs columns 'path' and 'speaker' (or 'actor')")
    direct = set(EMOTIONS) <= cols
    if not direct and not {"emotion", "intensity"} <= cols:
        raise ManifestError(str(p), f"needs columns {', '.join(EMOTIONS)} or emotion, intensity")
    default_corpus = p.resolve().parent.name.lower() or "corpus"
    paths, speakers, targets, corpora = [], [], [], []
    for i, row in enumerate(rows, start=2):
        rel = row["path"]
        if rel in KNOWN_DUPLICATES:
            continue
        try:
            if direct:
                t = np.array([float(row[e]) for e in EMOTIONS])
                if not (np.isfinite(t).all() and (t >= 0).all() and (t <= 1).all()):
                    raise ValueError("magnitudes must be in 0..1")  # noqa: TRY301
            else:
                maybe = ravdess_targets(row["emotion"], row["intensity"])
                if maybe is None:
                    continue
                t = maybe
        except (KeyError, ValueError) as exc:
            raise ManifestError(str(p), f"line {i}: {exc}") from None
        fp = Path(rel)
        corpus = (row.get("corpus") or default_corpus).strip()
        if not corpus or "/" in corpus:
            raise ManifestError(str(p), f"line {i}: a corpus name is a word without '/'")
        paths.append(fp if fp.is_absolute() else p.parent / fp)
        speakers.append(f"{corpus}/{row[speaker_col]}")
        targets.append(t)
        corpora.append(corpus)
    if not targets:
        raise ManifestError(str(p), "the manifest has no usable rows")
    return Manifest(tuple(paths), tuple(speakers), np.vstack(targets), tuple(corpora))


def file_features(
    path: Path, feature_set: str, augmentation: Augmentation | None = None
) -> npt.NDArray[np.float64]:
    """One feature vector for one file: the trimmed utterance as one sentence (of the file's
    transformed copy, with ``augmentation``)."""
    from predictor.augment import augment
    from predictor.extract import extract, find_sentences
    from predictor.features import FEATURE_SETS

    audio = read_audio(path)
    if augmentation is not None:
        samples = augment(audio.samples, audio.sample_rate, augmentation)
        audio = Audio(samples, audio.sample_rate, audio.source_rate)
    found = find_sentences(audio)
    if not found:
        return np.full(len(FEATURE_SETS[feature_set]), np.nan)
    whole = ((found[0][0], found[-1][1]),)
    ex = extract(audio, spans=whole, feature_set=feature_set)
    if ex.no_speech:
        return np.full(len(FEATURE_SETS[feature_set]), np.nan)
    return np.asarray(ex.features[0], np.float64)


def _lower_priority() -> None:
    os.nice(10)  # corpus extraction is background work on a shared machine (once per worker)


def _worker(args: tuple[str, str, Augmentation | None]) -> npt.NDArray[np.float64]:
    return file_features(Path(args[0]), args[1], args[2])


def _cache_key(
    paths: Iterable[Path], feature_set: str, augmentation: Augmentation | None = None
) -> str:
    from predictor.features import FEATURE_SETS, FEATURES_VERSION

    h = hashlib.sha256(f"{feature_set}|v{FEATURES_VERSION}".encode())
    if augmentation is not None:
        h.update(f"|augment:{augmentation.to_json()}".encode())
    h.update(",".join(FEATURE_SETS[feature_set]).encode())
    for p in paths:
        st = p.stat()
        h.update(f"{p}|{st.st_size}|{st.st_mtime_ns}\n".encode())
    return h.hexdigest()[:16]


def corpus_features(
    manifest: Manifest,
    feature_set: str,
    *,
    cache_dir: Path | None = None,
    workers: int = 2,
    augmentation: Augmentation | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> npt.NDArray[np.float64]:
    """Feature matrix of every manifest file (rows may be NaN where a file had no speech).

    The ``extended`` set is computed (its first 33 columns are ``paper33``) and the columns of
    ``feature_set`` returned. Cached in ``cache_dir`` as ``.npz`` keyed by the file list, sizes,
    mtimes and feature names (and the ``augmentation``: features of each file's transformed
    copy, :mod:`predictor.augment`).
    """
    from predictor.features import EXTENDED_FEATURES, FEATURE_SETS

    columns = [EXTENDED_FEATURES.index(n) for n in FEATURE_SETS[feature_set]]
    cache_file = None
    if cache_dir is not None:
        key = _cache_key(manifest.paths, "extended", augmentation)
        tag = "" if augmentation is None else f"-{augmentation.name}"
        cache_file = cache_dir / f"features-extended{tag}-{key}.npz"
        if cache_file.exists():
            with np.load(cache_file, allow_pickle=False) as z:
                return np.asarray(z["features"], np.float64)[:, columns]
    jobs = [(str(p), "extended", augmentation) for p in manifest.paths]
    rows: list[npt.NDArray[np.float64]] = []
    with ProcessPoolExecutor(max_workers=max(1, workers), initializer=_lower_priority) as pool:
        for i, row in enumerate(pool.map(_worker, jobs, chunksize=8), start=1):
            rows.append(row)
            if progress is not None:
                progress(i, len(jobs))
    features = np.vstack(rows)
    if cache_file is not None:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        np.savez(cache_file, features=features)
    return features[:, columns]


def corpora_features(
    manifest: Manifest,
    feature_set: str,
    *,
    cache_dir: Path | None = None,
    workers: int = 2,
    augmentation: Augmentation | None = None,
    augmented_corpora: Iterable[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> npt.NDArray[np.float64]:
    """:func:`corpus_features` corpus by corpus (so each corpus has its own cache file, reused
    whichever corpora are trained together), rows in manifest order.

    With ``augmentation``, only the corpora in ``augmented_corpora`` (default: all) are
    transformed; the rows of the others are NaN (no copy).
    """
    from predictor.features import FEATURE_SETS

    corp = np.asarray(manifest.corpora)
    out = np.full((len(manifest.paths), len(FEATURE_SETS[feature_set])), np.nan)
    wanted = None if augmented_corpora is None else set(augmented_corpora)
    for c in dict.fromkeys(manifest.corpora):
        if augmentation is not None and wanted is not None and c not in wanted:
            continue
        rows = corp == c
        out[rows] = corpus_features(
            manifest.subset(rows),
            feature_set,
            cache_dir=cache_dir,
            workers=workers,
            augmentation=augmentation,
            progress=progress,
        )
    return out
