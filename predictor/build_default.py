"""Rebuild the shipped model: ``python -m predictor.build_default [--data DIR] [--out STEM]``.

Reads RAVDESS ``labels.csv`` (the label mapping of :mod:`predictor.corpus`), extracts the
``extended`` features (cached in ``.cache/``), runs a nested speaker-grouped cross-validation for
the unseen-speaker metrics stored in the model, searches the hyperparameters with ``GroupKFold``
by actor on all 20 actors, fits on all of them (with transformed copies of the training files,
:data:`predictor.augment.DEFAULT_AUGMENTATIONS`) and writes ``predictor/data/default_model.npz``
and ``.json`` with the CC BY-NC-SA 4.0 notice and RAVDESS attribution. Deterministic: libsvm's SVR
has no randomness and the folds are fixed by actor.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from predictor.api import default_model_path


def _say(text: str, err: bool = False) -> None:
    """One line to stdout (or stderr), flushed so piped JSON lines arrive as they are made."""
    stream = sys.stderr if err else sys.stdout
    stream.write(text + "\n")
    stream.flush()


#: The corpus beside a checkout (../shared/data/ravdess).
DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "ravdess"


def main(argv: list[str] | None = None) -> int:
    """Build the default model; returns the exit status."""
    import numpy as np

    from predictor.augment import DEFAULT_AUGMENTATIONS
    from predictor.corpus import corpus_features, read_manifest
    from predictor.features import FEATURE_SETS
    from predictor.progress import ProgressBar
    from predictor.train import RAVDESS_NOTICE, train_from_features

    parser = argparse.ArgumentParser(prog="python -m predictor.build_default")
    parser.add_argument("--data", type=Path, default=DEFAULT_DATA, help="RAVDESS folder")
    parser.add_argument("--out", type=Path, default=default_model_path(), help="model stem")
    parser.add_argument("--cache", type=Path, default=Path(".cache"))
    parser.add_argument("--feature-set", default="extended", choices=sorted(FEATURE_SETS))
    args = parser.parse_args(argv)
    manifest = read_manifest(args.data / "labels.csv")
    x = corpus_features(
        manifest, args.feature_set, cache_dir=args.cache, progress=ProgressBar("features")
    )
    if np.isnan(x).any():
        _say("build_default: a corpus file gave no speech", err=True)
        return 1
    copies = [
        (
            aug,
            corpus_features(
                manifest,
                args.feature_set,
                cache_dir=args.cache,
                augmentation=aug,
                progress=ProgressBar(f"features {aug.name}"),
            ),
        )
        for aug in DEFAULT_AUGMENTATIONS
    ]
    model = train_from_features(
        x,
        manifest.targets,
        manifest.speakers,
        feature_set=args.feature_set,
        feature_names=FEATURE_SETS[args.feature_set],
        adapt=True,
        nested=True,
        augmented=copies,
        progress=ProgressBar("training"),
        extra_meta={
            **RAVDESS_NOTICE,
            "training": {
                "corpus": "RAVDESS speech, actors 1-20, 16 kHz mono FLAC",
                "files": len(manifest.paths),
                "speakers": len(set(manifest.speakers)),
                "labels": "labelled emotion 0.5 (normal) / 1.0 (strong), others 0; neutral and "
                "calm 0 for all; disgust left out; the duplicate "
                "Actor_07/03-01-03-01-02-02-07 left out",
                "command": "python -m predictor.build_default",
            },
        },
    )
    npz, js = model.save(args.out)
    cv = model.meta["cv_metrics"]
    _say(f"{model.id}: {npz}, {js}")
    _say(
        f"nested CV (unseen actors, online adaptation): mean r {cv['model']['mean_r']:.3f}, "
        f"mean RMSE {cv['model']['mean_rmse']:.3f}; baseline RMSE "
        f"{cv['baseline']['mean_rmse']:.3f}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
