"""``emomorph train MANIFEST.csv --out MODEL``: fit a model with speaker-grouped CV."""

from __future__ import annotations

import argparse
from pathlib import Path

from agent_bridge.commands._output import say as _say

NAME = "train"
HELP = "train an emotion model on a manifest, hyperparameters by speaker-grouped CV"
ORDER = 40


def register(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``emomorph train``."""
    parser.add_argument(
        "manifest",
        metavar="MANIFEST.csv",
        help="CSV: path, speaker, and happy..surprised or emotion + intensity",
    )
    parser.add_argument(
        "--out",
        required=True,
        metavar="MODEL",
        help="model path stem; writes MODEL.npz and MODEL.json",
    )
    parser.add_argument("--feature-set", default="extended", choices=("extended", "paper33"))
    parser.add_argument(
        "--no-adapt",
        action="store_true",
        help="train on raw features (no per-speaker normalisation)",
    )
    parser.add_argument(
        "--grid",
        default="full",
        choices=("full", "quick"),
        help="hyperparameter grid (quick: one candidate, for trials)",
    )
    parser.add_argument(
        "--nested",
        action="store_true",
        help="also run a nested CV and store its unseen-speaker metrics",
    )
    parser.add_argument(
        "--augment",
        action="store_true",
        help="train also on voice-shifted copies of the files (the shipped recipe; slower)",
    )
    parser.add_argument(
        "--cache", default=".cache", metavar="DIR", help="feature cache folder (default .cache)"
    )
    parser.add_argument("--workers", type=int, default=2, help="feature extraction processes")


def run(args: argparse.Namespace) -> int:
    """Extract (cached), search, fit, save."""
    import numpy as np

    from predictor import PredictorError
    from predictor.augment import DEFAULT_AUGMENTATIONS
    from predictor.corpus import corpus_features, read_manifest
    from predictor.features import FEATURE_SETS
    from predictor.progress import ProgressBar
    from predictor.train import grid_by_name, train_from_features

    try:
        manifest = read_manifest(args.manifest)
        x = corpus_features(
            manifest,
            args.feature_set,
            cache_dir=Path(args.cache),
            workers=args.workers,
            progress=ProgressBar("features"),
        )
        copies = [
            (
                aug,
                corpus_features(
                    manifest,
                    args.feature_set,
                    cache_dir=Path(args.cache),
                    workers=args.workers,
                    augmentation=aug,
                    progress=ProgressBar(f"features {aug.name}"),
                ),
            )
            for aug in (DEFAULT_AUGMENTATIONS if args.augment else ())
        ]
    except PredictorError as exc:
        _say(f"emomorph train: {exc}", err=True)
        return 2
    # Files without speech have NaN rows; they cannot be trained on.
    keep = [bool(v) for v in np.asarray(np.isfinite(x).all(axis=1), dtype=bool)]
    if not all(keep):
        _say(f"emomorph train: {keep.count(False)} files without speech left out", err=True)
    speakers = [s for s, k in zip(manifest.speakers, keep, strict=True) if k]
    copies = [(aug, c[np.asarray(keep)]) for aug, c in copies]
    model = train_from_features(
        x[np.asarray(keep)],
        manifest.targets[np.asarray(keep)],
        speakers,
        feature_set=args.feature_set,
        feature_names=FEATURE_SETS[args.feature_set],
        adapt=not args.no_adapt,
        grid=grid_by_name(args.grid),
        nested=args.nested,
        augmented=copies,
        progress=ProgressBar("training"),
        extra_meta={
            "training": {
                "manifest": Path(args.manifest).name,
                "files": sum(keep),
                "speakers": len(set(speakers)),
            }
        },
    )
    npz, js = model.save(args.out)
    cv = model.meta["cv_metrics"]
    _say(
        f"model {model.id}: {npz} + {js.name}; hyperparameters "
        f"{model.meta['hyperparameters']}; grid-search mean r "
        f"{cv['grid_search']['best_mean_r']:.3f}, RMSE {cv['grid_search']['best_mean_rmse']:.3f}"
    )
    if "model" in cv:
        _say(
            f"nested CV on unseen speakers: mean r {cv['model']['mean_r']:.3f}, "
            f"RMSE {cv['model']['mean_rmse']:.3f}"
        )
    return 0
