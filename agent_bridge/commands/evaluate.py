"""``emomorph evaluate MANIFEST.csv --model MODEL``: per-emotion r and RMSE on unseen speakers."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from agent_bridge.commands._output import say as _say

NAME = "evaluate"
HELP = "per-emotion Pearson r and RMSE with speaker-grouped folds, beside a mean baseline"
ORDER = 41


def register(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``emomorph evaluate``."""
    parser.add_argument("manifest", metavar="MANIFEST.csv")
    parser.add_argument(
        "--model",
        metavar="MODEL",
        help="model whose recipe (features, hyperparameters, adaptation) is "
        "cross-validated (default: the shipped model)",
    )
    parser.add_argument(
        "--mode",
        default="nested",
        choices=("nested", "fixed", "as-is"),
        help="nested: re-tune in every fold (unseen speakers, the benchmark); "
        "fixed: the model's hyperparameters re-fitted per fold; as-is: apply the "
        "model unchanged (for a corpus it was not trained on)",
    )
    parser.add_argument(
        "--no-adapt", action="store_true", help="evaluate without speaker adaptation"
    )
    parser.add_argument("--json", metavar="OUT.json", help="also write the metrics as JSON")
    parser.add_argument("--cache", default=".cache", metavar="DIR")
    parser.add_argument("--workers", type=int, default=2)


def format_table(rows: dict[str, dict[str, object]]) -> str:
    """The paper's Table 1 form: one row per emotion, r and RMSE per system, then means."""
    from schemas import EMOTIONS

    names = list(rows)
    head = f"{'emotion':<11}" + "".join(f"{n + ' r':>20}{n + ' RMSE':>20}" for n in names)
    lines = [head]
    for e in (*EMOTIONS, "mean"):
        cells = ""
        for n in names:
            m = rows[n]
            r = m["mean_r"] if e == "mean" else m["r"][e]  # type: ignore[index]
            rmse = m["mean_rmse"] if e == "mean" else m["rmse"][e]  # type: ignore[index]
            cells += f"{r:>20.3f}{rmse:>20.3f}"
        lines.append(f"{e:<11}{cells}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    """Cross-validate and print the table."""
    import numpy as np

    from predictor import PredictorError, load_model
    from predictor.api import load_default_model
    from predictor.augment import augmentations_from_meta
    from predictor.corpus import corpus_features, read_manifest
    from predictor.features import EXTENDED_FEATURES
    from predictor.progress import ProgressBar
    from predictor.train import (
        DEFAULT_GRID,
        evaluate_model,
        grouped_cv_fixed,
        metrics,
        nested_cv,
    )

    try:
        model = load_model(args.model) if args.model else load_default_model()
        manifest = read_manifest(args.manifest)
        x = corpus_features(
            manifest,
            "extended",
            cache_dir=Path(args.cache),
            workers=args.workers,
            progress=ProgressBar("features"),
        )
        # The model's own columns, by name (an older model may read fewer than the set has now).
        columns = [EXTENDED_FEATURES.index(n) for n in model.feature_names]
        x = x[:, columns]
        # The recipe's training copies (cross-validation modes re-fit with them).
        copies = [
            (
                aug,
                corpus_features(
                    manifest,
                    "extended",
                    cache_dir=Path(args.cache),
                    workers=args.workers,
                    augmentation=aug,
                    progress=ProgressBar(f"features {aug.name}"),
                )[:, columns],
            )
            for aug in (augmentations_from_meta(model.meta) if args.mode != "as-is" else ())
        ]
    except PredictorError as exc:
        _say(f"emomorph evaluate: {exc}", err=True)
        return 2
    keep = [bool(v) for v in np.asarray(np.isfinite(x).all(axis=1), dtype=bool)]
    x, y = x[np.asarray(keep)], manifest.targets[np.asarray(keep)]
    speakers = [s for s, k in zip(manifest.speakers, keep, strict=True) if k]
    copies = [(aug, c[np.asarray(keep)]) for aug, c in copies]
    adapt = model.speaker_normalised and not args.no_adapt
    hp = model.meta["hyperparameters"]
    params = {
        "C": float(hp["C"]),
        "gamma": float(model.meta["gamma"]),
        "epsilon": float(hp["epsilon"]),
    }
    weighting = str(hp.get("feature_weighting", "none"))
    adapt_outputs = adapt and model.output_adaptation
    if args.mode == "as-is":
        # The baseline knows the evaluated corpus's own mean: a generous baseline.
        baseline = metrics(y * 0 + y.mean(axis=0), y)
        result = {
            "model": evaluate_model(model, x, y, speakers, adapt=adapt).to_json(),
            "baseline": baseline.to_json(),
        }
    else:
        if args.mode == "nested":
            cv = nested_cv(
                x,
                y,
                speakers,
                adapt=adapt,
                grid=DEFAULT_GRID,
                warmup=model.warmup,
                weighting=weighting,
                adapt_outputs=adapt_outputs,
                augmented=copies,
                progress=ProgressBar("cross-validation"),
            )
        else:
            cv = grouped_cv_fixed(
                x,
                y,
                speakers,
                adapt=adapt,
                params=params,
                warmup=model.warmup,
                weighting=weighting,
                adapt_outputs=adapt_outputs,
                augmented=copies,
            )
        result = cv.to_json()
    report = {
        "model": model.id,
        "manifest": str(args.manifest),
        "mode": args.mode,
        "adaptation": adapt,
        "augmentation": [aug.name for aug, _ in copies],
        "files": sum(keep),
        "speakers": len(set(speakers)),
        "metrics": result,
    }
    _say(
        f"{model.id} on {report['files']} files of {report['speakers']} speakers, "
        f"mode {args.mode}, adaptation {'on' if adapt else 'off'}"
    )
    _say(format_table({"model": result["model"], "mean baseline": result["baseline"]}))
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n", encoding="utf-8")
    return 0
