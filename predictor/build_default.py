"""Rebuild the shipped model: ``python -m predictor.build_default [--data DIR] [--out STEM]``.

Reads the ``labels.csv`` of RAVDESS and nEMO (the label mapping of :mod:`predictor.corpus`),
extracts the ``extended`` features (cached in ``.cache/``, one file per corpus and copy set),
and trains the recipe :data:`DEFAULT_RECIPE` with :func:`predictor.crossval.train`: a nested
cross-validation with corpus folds by speaker for the unseen-speaker metrics stored in the
model, the hyperparameter search on all 26 speakers, calibration and confidence tables from the
search's out-of-fold predictions, the fit on every file (RAVDESS files also as voice-shifted
copies, :data:`predictor.augment.DEFAULT_AUGMENTATIONS`). Writes
``predictor/data/default_model.npz`` and ``.json`` with the CC BY-NC-SA 4.0 notice and the
attribution of both corpora. Deterministic: libsvm's SVR and the isotonic fits have no
randomness, the folds are fixed by speaker and the online order by a fixed seed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from predictor.api import default_model_path
from predictor.corpus import Manifest
from predictor.crossval import Recipe, Rows

#: Corpora beside a checkout (../shared/data/).
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
#: The corpora of the shipped model (every file of each), and those whose files also train as
#: voice-shifted copies. RAVDESS's copies keep its 20 actors from being outweighed by nEMO's
#: 2,953 files; copies of nEMO's act like a heavier nEMO weight and gained nothing beyond it
#: (docs/PREDICTOR.md, "Weighing the corpora").
CORPORA = ("ravdess", "nemo")
AUGMENTED_CORPORA: tuple[str, ...] = ("ravdess",)
#: The shipped recipe: extended features, per-speaker normalisation, relevance weighting,
#: RAVDESS copies, nEMO rows at weight 0.3. Each nEMO gain costs RAVDESS (all five outer folds,
#: C 1, gamma 0.005, RAVDESS / nEMO test r: RAVDESS alone 0.698 / 0.243; nEMO weight 0.1 0.681 /
#: 0.516, 0.2 0.668 / 0.576, 0.3 0.657 / 0.601, 0.5 0.643 / 0.620). 0.3 is the lightest weight
#: that reaches nEMO's target, so the weight is fixed there rather than searched (the search's
#: score, the mean over corpora, would trade RAVDESS for nEMO one for one).
NEMO_WEIGHT = 0.3
DEFAULT_RECIPE = Recipe(
    "shipped",
    grid={"C": (1.0,), "gamma": (0.0025, 0.005), "epsilon": (0.1,)},
    copies=bool(AUGMENTED_CORPORA),
    corpus_weights=(("nemo", NEMO_WEIGHT),),
)

LICENSE = (
    "CC BY-NC-SA 4.0 (https://creativecommons.org/licenses/by-nc-sa/4.0/): this model is trained "
    "on RAVDESS and nEMO and carries their license; non-commercial use, share alike, with "
    "attribution. The emomorph code is GPL-3.0-or-later."
)
ATTRIBUTION = (
    "Livingstone S. R., Russo F. A. (2018). The Ryerson Audio-Visual Database of Emotional "
    "Speech and Song (RAVDESS). PLoS ONE 13(5): e0196391. doi:10.1371/journal.pone.0196391. "
    "Data: doi:10.5281/zenodo.1188976. -- Christop I. (2024). nEMO: Dataset of Emotional Speech "
    "in Polish. Proceedings of LREC-COLING 2024, pp. 12111-12116 "
    "(aclanthology.org/2024.lrec-main.1059); data: the amu-cai/nEMO repository."
)


def _say(text: str, err: bool = False) -> None:
    """One line to stdout (or stderr), flushed so piped JSON lines arrive as they are made."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + "\n")
    stream.flush()


def load_rows(data: Path, cache: Path, feature_set: str = "extended") -> tuple[Manifest, Rows]:
    """The manifest of both corpora and their :class:`predictor.crossval.Rows` (cached
    features; copies of :data:`AUGMENTED_CORPORA` only)."""
    from predictor.augment import DEFAULT_AUGMENTATIONS
    from predictor.corpus import corpora_features, read_manifests
    from predictor.progress import ProgressBar

    manifest = read_manifests([data / c / "labels.csv" for c in CORPORA])
    x = corpora_features(manifest, feature_set, cache_dir=cache, progress=ProgressBar("features"))
    copies = tuple(
        corpora_features(
            manifest,
            feature_set,
            cache_dir=cache,
            augmentation=aug,
            augmented_corpora=AUGMENTED_CORPORA,
            progress=ProgressBar(f"features {aug.name}"),
        )
        for aug in (DEFAULT_AUGMENTATIONS if AUGMENTED_CORPORA else ())
    )
    return manifest, Rows(x, manifest.targets, manifest.speakers, manifest.corpora, copies)


def main(argv: list[str] | None = None) -> int:
    """Build the default model; returns the exit status."""
    import numpy as np

    from predictor.augment import DEFAULT_AUGMENTATIONS
    from predictor.crossval import train
    from predictor.features import FEATURE_SETS
    from predictor.progress import ProgressBar
    from predictor.train import AUGMENTATION_NORMALISATION

    parser = argparse.ArgumentParser(prog="python -m predictor.build_default")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="folder of the corpora")
    parser.add_argument("--out", type=Path, default=default_model_path(), help="model stem")
    parser.add_argument("--cache", type=Path, default=Path(".cache"))
    parser.add_argument(
        "--no-nested", action="store_true", help="skip the nested CV (trials; not the shipped file)"
    )
    args = parser.parse_args(argv)
    manifest, rows = load_rows(args.data, args.cache)
    if np.isnan(rows.x).any():
        _say("build_default: a corpus file gave no speech", err=True)
        return 1
    corp = np.asarray(manifest.corpora)
    model, _ = train(
        rows,
        DEFAULT_RECIPE,
        feature_set="extended",
        feature_names=FEATURE_SETS["extended"],
        nested_cv=not args.no_nested,
        progress=ProgressBar("training"),
        extra_meta={
            "license": LICENSE,
            "attribution": ATTRIBUTION,
            "training": {
                "corpora": {
                    "ravdess": "RAVDESS speech, actors 1-20, 16 kHz mono FLAC",
                    "nemo": "nEMO, speakers EB0 KD0 KS0 MP0 TP0 WR0, 16 kHz mono FLAC, every "
                    f"file; rows weighted {NEMO_WEIGHT}",
                },
                "files": {c: int((corp == c).sum()) for c in CORPORA},
                "speakers": {
                    c: len({s for s, k in zip(manifest.speakers, corp == c, strict=True) if k})
                    for c in CORPORA
                },
                "labels": "labelled emotion 0.5 (RAVDESS normal) / 1.0 (RAVDESS strong; nEMO, "
                "one unlabelled intensity), others 0; neutral and calm 0 for all; disgust "
                "left out; the duplicate Actor_07/03-01-03-01-02-02-07 left out",
                "normalisation": "per speaker, online; corpus-balanced population prior and "
                "output centre (predictor.crossval)",
                "command": "python -m predictor.build_default",
            },
            **(
                {
                    "augmentation": {
                        "copies": [aug.to_json() for aug in DEFAULT_AUGMENTATIONS],
                        "corpora": list(AUGMENTED_CORPORA),
                        "normalisation": AUGMENTATION_NORMALISATION,
                        "labels": "each copy has its source file's labels",
                        "rows": [int((~np.isnan(c).any(axis=1)).sum()) for c in rows.copies],
                    }
                }
                if rows.copies
                else {}
            ),
        },
    )
    npz, js = model.save(args.out)
    _say(f"{model.id}: {npz}, {js}")
    cv = model.meta["cv_metrics"]
    for c in CORPORA:
        if c in cv:
            m = cv[c]["adapted_calibrated"]
            _say(
                f"nested CV, {c} speakers unseen, adapted online, calibrated: mean r "
                f"{m['mean_r']:.3f}, RMSE {m['mean_rmse']:.3f}, calibration error "
                f"{m['mean_ece']:.3f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
