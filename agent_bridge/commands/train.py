"""``emomorph train MANIFEST.csv... --out MODEL``: fit a model with speaker-grouped CV, one or
several corpora (:mod:`predictor.crossval`)."""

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
        nargs="+",
        metavar="MANIFEST.csv",
        help="CSV: path, speaker, and happy..surprised or emotion + intensity; optional corpus "
        "(default: the manifest's folder name); several manifests train one model",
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
        "--augment-corpus",
        action="append",
        metavar="NAME",
        help="with --augment: copy only this corpus's files (repeatable; default: every corpus)",
    )
    parser.add_argument(
        "--cache", default=".cache", metavar="DIR", help="feature cache folder (default .cache)"
    )
    parser.add_argument("--workers", type=int, default=2, help="feature extraction processes")


def run(args: argparse.Namespace) -> int:
    """Extract (cached), search, calibrate, fit, save."""
    import numpy as np

    from predictor import PredictorError
    from predictor.augment import DEFAULT_AUGMENTATIONS
    from predictor.corpus import corpora_features, read_manifests
    from predictor.crossval import Recipe, Rows, train
    from predictor.features import FEATURE_SETS
    from predictor.progress import ProgressBar
    from predictor.train import AUGMENTATION_NORMALISATION, grid_by_name

    try:
        manifest = read_manifests(args.manifest)
        x = corpora_features(
            manifest,
            args.feature_set,
            cache_dir=Path(args.cache),
            workers=args.workers,
            progress=ProgressBar("features"),
        )
        copies = [
            corpora_features(
                manifest,
                args.feature_set,
                cache_dir=Path(args.cache),
                workers=args.workers,
                augmentation=aug,
                augmented_corpora=args.augment_corpus,
                progress=ProgressBar(f"features {aug.name}"),
            )
            for aug in (DEFAULT_AUGMENTATIONS if args.augment else ())
        ]
    except PredictorError as exc:
        _say(f"emomorph train: {exc}", err=True)
        return 2
    # Files without speech have NaN rows; they cannot be trained on.
    keep = np.asarray(np.isfinite(x).all(axis=1), dtype=bool)
    if not keep.all():
        _say(f"emomorph train: {int((~keep).sum())} files without speech left out", err=True)
    kept = manifest.subset(keep)
    rows = Rows(x[keep], kept.targets, kept.speakers, kept.corpora, tuple(c[keep] for c in copies))
    meta: dict[str, object] = {
        "training": {
            "manifests": [Path(m).name for m in args.manifest],
            "corpora": sorted(set(kept.corpora)),
            "files": int(keep.sum()),
            "speakers": len(set(kept.speakers)),
        }
    }
    if copies:
        meta["augmentation"] = {
            "copies": [aug.to_json() for aug in DEFAULT_AUGMENTATIONS],
            "corpora": args.augment_corpus or sorted(set(kept.corpora)),
            "normalisation": AUGMENTATION_NORMALISATION,
            "labels": "each copy has its source file's labels",
            "rows": [int((~np.isnan(c[keep]).any(axis=1)).sum()) for c in copies],
        }
    recipe = Recipe(
        "cli", grid=grid_by_name(args.grid), adapt=not args.no_adapt, copies=bool(copies)
    )
    model, _ = train(
        rows,
        recipe,
        feature_set=args.feature_set,
        feature_names=FEATURE_SETS[args.feature_set],
        nested_cv=args.nested,
        search_splits=5,
        progress=ProgressBar("training"),
        extra_meta=meta,
    )
    npz, js = model.save(args.out)
    cv = model.meta["cv_metrics"]
    best = max(cv["grid_search"]["scores"], key=lambda s: s["mean_r"])
    _say(
        f"model {model.id}: {npz} + {js.name}; hyperparameters "
        f"{model.meta['hyperparameters']}; grid-search mean r {best['mean_r']:.3f}, "
        f"RMSE {best['mean_rmse']:.3f}"
    )
    for corpus in sorted(set(kept.corpora)) if args.nested else ():
        m = cv[corpus]["adapted_calibrated"]
        _say(
            f"nested CV, {corpus} speakers unseen: mean r {m['mean_r']:.3f}, "
            f"RMSE {m['mean_rmse']:.3f}, calibration error {m['mean_ece']:.3f}"
        )
    return 0
