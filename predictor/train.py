"""Training and evaluation with speaker-grouped cross-validation.

Protocol (never a single split):

- Hyperparameters (C, gamma, epsilon; shared by the five SVRs so one kernel serves all) are chosen
  by grid search with ``GroupKFold`` by speaker, scored by mean Pearson r over the five emotions
  (the paper's Table 1 measure), ties broken by mean RMSE.
- Accuracy on unseen speakers is nested: outer ``GroupKFold`` by speaker; on each outer training
  part the grid search runs again (inner ``GroupKFold``), the tuned model is fitted on it and
  evaluated on the outer test speakers, who took no part in training or tuning.
- With speaker adaptation, training speakers are z-normalised with their full statistics (shrunk
  with the warm-up, :mod:`predictor.adapt`), and each test speaker is adapted *online*: their
  files in a fixed shuffled order, each normalised with the statistics of the files before it and
  itself, as the bridge does live.
- The baseline predicts the training part's mean magnitudes.
- Augmentation (:mod:`predictor.augment`): transformed copies of the *training* speakers' files
  join their training part (same labels, same speaker, so a copy never crosses a fold and is
  normalised with its speaker's own files); validation and test rows are always originals.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.adapt import DEFAULT_WARMUP, RunningStats, SpeakerAdapter, shrunk_moments
from predictor.augment import Augmentation
from predictor.model import Model
from schemas import EMOTIONS

FloatArray = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
Progress = Callable[[int, int], None]
#: Transformed copies of the corpus: the transform and feature rows aligned with the original
#: rows (NaN where a copy gave no speech; such copies are left out).
AugmentedFeatures = tuple[Augmentation, FloatArray]
#: How copies are normalised (recorded in the model): with their speaker's original files.
AUGMENTATION_NORMALISATION = "pooled with the speaker's own files"

#: The default search grid. gamma around scikit-learn's "scale" (1 / n_features on standardised
#: data) for both feature sets; epsilon below the 0.5 label step.
DEFAULT_GRID: dict[str, tuple[float, ...]] = {
    "C": (0.3, 1.0, 3.0),
    "gamma": (0.0025, 0.005, 0.01, 0.02),
    "epsilon": (0.05, 0.1),
}
QUICK_GRID: dict[str, tuple[float, ...]] = {"C": (1.0,), "gamma": (0.01,), "epsilon": (0.1,)}
#: Feature weighting of the default recipe (:func:`predictor.estimator.relevance_weights`).
DEFAULT_WEIGHTING = "relevance"
SHUFFLE_SEED = 20181  # fixed: the online-adaptation order of test files is reproducible


@dataclass(frozen=True)
class Metrics:
    """Per-emotion Pearson r and RMSE (five values each, :data:`schemas.EMOTIONS` order)."""

    r: tuple[float, ...]
    rmse: tuple[float, ...]

    @property
    def mean_r(self) -> float:
        """Mean of the per-emotion correlations."""
        return float(np.mean(self.r))

    @property
    def mean_rmse(self) -> float:
        """Mean of the per-emotion RMSEs."""
        return float(np.mean(self.rmse))

    def to_json(self) -> dict[str, Any]:
        """Plain JSON: per emotion and means, rounded to 4 digits."""
        return {
            "r": {e: round(v, 4) for e, v in zip(EMOTIONS, self.r, strict=True)},
            "rmse": {e: round(v, 4) for e, v in zip(EMOTIONS, self.rmse, strict=True)},
            "mean_r": round(self.mean_r, 4),
            "mean_rmse": round(self.mean_rmse, 4),
        }


def metrics(pred: FloatArray, truth: FloatArray) -> Metrics:
    """Pearson r (0 where a prediction is constant) and RMSE per emotion."""
    r, rmse = [], []
    for k in range(truth.shape[1]):
        p, t = pred[:, k], truth[:, k]
        r.append(float(np.corrcoef(p, t)[0, 1]) if p.std() > 0 and t.std() > 0 else 0.0)
        rmse.append(float(np.sqrt(np.mean((p - t) ** 2))))
    return Metrics(tuple(r), tuple(rmse))


def population_prior(x: FloatArray, speakers: Sequence[str]) -> tuple[FloatArray, FloatArray]:
    """Mean of the speakers' means and mean of their variances (the adapter's prior)."""
    g = np.asarray(speakers)
    names = sorted(set(speakers))
    means = np.vstack([x[g == s].mean(axis=0) for s in names])
    variances = np.vstack([x[g == s].var(axis=0) for s in names])
    return means.mean(axis=0), variances.mean(axis=0)


def normalise_speakers(
    x: FloatArray,
    speakers: Sequence[str],
    prior: tuple[FloatArray, FloatArray],
    warmup: float = DEFAULT_WARMUP,
) -> FloatArray:
    """z-scores of each speaker's rows against all of that speaker's rows (training form)."""
    g = np.asarray(speakers)
    z = np.empty_like(x)
    for s in sorted(set(speakers)):
        rows = g == s
        stats = RunningStats(
            int(rows.sum()), x[rows].mean(axis=0), x[rows].var(axis=0) * rows.sum()
        )
        mean, var = shrunk_moments(stats, prior[0], prior[1], warmup)
        z[rows] = (x[rows] - mean) / np.sqrt(var)
    return z


def online_normalise(
    x: FloatArray,
    speakers: Sequence[str],
    prior: tuple[FloatArray, FloatArray],
    warmup: float = DEFAULT_WARMUP,
    seed: int = SHUFFLE_SEED,
) -> FloatArray:
    """z-scores as a live adapter gives them: each speaker's files in a shuffled order."""
    g = np.asarray(speakers)
    rng = np.random.default_rng(seed)
    adapter = SpeakerAdapter(tuple(str(i) for i in range(x.shape[1])), warmup=warmup)
    z = np.empty_like(x)
    for s in sorted(set(speakers)):
        for i in rng.permutation(np.flatnonzero(g == s)):
            adapter.update(s, x[i : i + 1])
            z[i] = adapter.normalise(s, x[i : i + 1], prior[0], prior[1])[0]
    return z


def online_adapt_outputs(
    pred: FloatArray,
    speakers: Sequence[str],
    output_prior: FloatArray,
    warmup: float = DEFAULT_WARMUP,
    seed: int = SHUFFLE_SEED,
) -> FloatArray:
    """Output adaptation as a live adapter does it (file order of :func:`online_normalise`)."""
    g = np.asarray(speakers)
    rng = np.random.default_rng(seed)
    adapter = SpeakerAdapter((), warmup=warmup)
    out = np.empty_like(pred)
    for s in sorted(set(speakers)):
        for i in rng.permutation(np.flatnonzero(g == s)):
            out[i] = adapter.adapt_outputs(s, pred[i : i + 1], output_prior)[0]
    return out


def with_copies(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    copies: Sequence[FloatArray],
) -> tuple[FloatArray, FloatArray, list[str], BoolArray]:
    """Rows ``x`` followed by each copy's rows that have no NaN (labels and speaker of their
    source), and the mask of the original rows."""
    xs, ys, ss, orig = [x], [y], [list(speakers)], [np.ones(len(x), bool)]
    for c in copies:
        if c.shape != x.shape:
            raise ValueError(f"copy rows {c.shape} do not match the original rows {x.shape}")
        keep = np.asarray(~np.isnan(c).any(axis=1), bool)
        xs.append(c[keep])
        ys.append(y[keep])
        ss.append([s for s, k in zip(speakers, keep.tolist(), strict=True) if k])
        orig.append(np.zeros(int(keep.sum()), bool))
    return np.vstack(xs), np.vstack(ys), [s for part in ss for s in part], np.concatenate(orig)


def _fit(
    x: FloatArray, y: FloatArray, params: dict[str, float], weighting: str = DEFAULT_WEIGHTING
) -> Any:
    from predictor.estimator import EmotionSVR

    return EmotionSVR(
        C=params["C"],
        gamma=params["gamma"],
        epsilon=params["epsilon"],
        feature_weighting=weighting,
    ).fit(x, y)


def _grid(grid: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    keys = sorted(grid)
    return [
        dict(zip(keys, values, strict=True))
        for values in itertools.product(*(grid[k] for k in keys))
    ]


def grid_search(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    *,
    grid: dict[str, tuple[float, ...]] = DEFAULT_GRID,
    n_splits: int = 5,
    weighting: str = DEFAULT_WEIGHTING,
    scored: BoolArray | None = None,
    progress: Progress | None = None,
) -> tuple[dict[str, float], list[dict[str, Any]]]:
    """Best hyperparameters by ``GroupKFold`` by speaker (x already normalised as wanted).

    ``scored`` marks the rows that are predicted and scored in the validation folds (the
    originals, when augmented copies are among the rows; copies still train). Default: all.

    Returns:
        The best parameters and every candidate's scores.
    """
    from sklearn.model_selection import GroupKFold

    groups = np.asarray(speakers)
    keep = np.ones(len(x), bool) if scored is None else np.asarray(scored, bool)
    folds = list(GroupKFold(n_splits=min(n_splits, len(set(speakers)))).split(x, y, groups))
    candidates = _grid(grid)
    results: list[dict[str, Any]] = []
    done, total = 0, len(candidates) * len(folds)
    for params in candidates:
        pred = np.zeros_like(y)
        for train, test_all in folds:
            test = test_all[keep[test_all]]
            pred[test] = _fit(x[train], y[train], params, weighting).predict(x[test])
            done += 1
            if progress is not None:
                progress(done, total)
        m = metrics(pred[keep], y[keep])
        results.append({"params": params, "mean_r": m.mean_r, "mean_rmse": m.mean_rmse})
    best = max(results, key=lambda r: (round(r["mean_r"], 4), -r["mean_rmse"]))
    return dict(best["params"]), results


@dataclass(frozen=True)
class CVResult:
    """Outer-fold predictions of a nested cross-validation.

    Attributes:
        model: metrics of the tuned model on unseen speakers.
        baseline: metrics of predicting the training mean.
        params: the hyperparameters each outer fold chose.
    """

    model: Metrics
    baseline: Metrics
    params: tuple[dict[str, float], ...]

    def to_json(self) -> dict[str, Any]:
        """Plain JSON."""
        return {
            "model": self.model.to_json(),
            "baseline": self.baseline.to_json(),
            "fold_params": list(self.params),
        }


def nested_cv(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    *,
    adapt: bool,
    grid: dict[str, tuple[float, ...]] = DEFAULT_GRID,
    outer_splits: int = 5,
    inner_splits: int = 4,
    warmup: float = DEFAULT_WARMUP,
    weighting: str = DEFAULT_WEIGHTING,
    adapt_outputs: bool | None = None,
    augmented: Sequence[AugmentedFeatures] = (),
    progress: Progress | None = None,
) -> CVResult:
    """Accuracy on speakers never used in training or tuning (see the module docstring).

    ``adapt_outputs`` (default: ``adapt``) re-centres each test speaker's predictions online
    (:meth:`predictor.adapt.SpeakerAdapter.adapt_outputs`) around the training mean.
    ``augmented`` copies of the outer training speakers' rows join each training part (and the
    inner search's training folds); the outer folds are made on the original rows.
    """
    if adapt_outputs is None:
        adapt_outputs = adapt
    if adapt_outputs and not adapt:
        raise ValueError("output adaptation needs speaker adaptation")
    from sklearn.model_selection import GroupKFold

    groups = np.asarray(speakers)
    outer = list(GroupKFold(n_splits=outer_splits).split(x, y, groups))
    pred = np.zeros_like(y)
    base = np.zeros_like(y)
    chosen = []
    for i, (train, test) in enumerate(outer):
        tr_speakers = [speakers[j] for j in train]
        te_speakers = [speakers[j] for j in test]
        x_all, y_train, all_speakers, original = with_copies(
            x[train], y[train], tr_speakers, [c[train] for _, c in augmented]
        )
        if adapt:
            prior = population_prior(x[train], tr_speakers)
            x_train = normalise_speakers(x_all, all_speakers, prior, warmup)
            x_test = online_normalise(x[test], te_speakers, prior, warmup)
        else:
            x_train, x_test = x_all, x[test]

        def inner_progress(done: int, total: int, fold: int = i) -> None:
            if progress is not None:
                progress(fold * total + done, outer_splits * total)

        params, _ = grid_search(
            x_train,
            y_train,
            all_speakers,
            grid=grid,
            n_splits=inner_splits,
            weighting=weighting,
            scored=original,
            progress=inner_progress,
        )
        chosen.append(params)
        pred[test] = _fit(x_train, y_train, params, weighting).predict(x_test)
        if adapt_outputs:
            pred[test] = online_adapt_outputs(
                pred[test], te_speakers, y[train].mean(axis=0), warmup
            )
        base[test] = y[train].mean(axis=0)
    return CVResult(metrics(pred, y), metrics(base, y), tuple(chosen))


def evaluate_model(
    model: Model, x: FloatArray, y: FloatArray, speakers: Sequence[str], *, adapt: bool
) -> Metrics:
    """Metrics of a trained model on rows of its feature order (adaptation online per speaker;
    the model's calibration applied last, as :func:`predictor.api.predict_rows` does)."""
    if model.speaker_normalised:
        prior = (model.arrays["prior_mean"], model.arrays["prior_var"])
        if adapt:
            z = online_normalise(x, speakers, prior, model.warmup)
        else:
            z = (x - prior[0]) / np.sqrt(np.maximum(prior[1], 1e-12))
        pred = model.predict_features(z)
        if adapt and model.output_adaptation:
            pred = online_adapt_outputs(pred, speakers, model.arrays["output_prior"], model.warmup)
        return metrics(model.calibrate(pred), y)
    return metrics(model.calibrate(model.predict_features(x)), y)


def train_model(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    *,
    feature_set: str,
    feature_names: Sequence[str],
    adapt: bool,
    params: dict[str, float],
    warmup: float = DEFAULT_WARMUP,
    weighting: str = DEFAULT_WEIGHTING,
    adapt_outputs: bool | None = None,
    augmented: Sequence[AugmentedFeatures] = (),
    extra_meta: dict[str, Any] | None = None,
) -> Model:
    """Fit on all rows (and their ``augmented`` copies) and export a :class:`Model`
    (``adapt_outputs`` defaults to ``adapt``); the copies' transforms go into the metadata."""
    if adapt_outputs is None:
        adapt_outputs = adapt
    x_all, y_all, all_speakers, _ = with_copies(x, y, speakers, [c for _, c in augmented])
    if augmented:
        extra_meta = {**(extra_meta or {}), "augmentation": augmentation_meta(augmented)}
    if adapt:
        prior = population_prior(x, speakers)
        est = _fit(normalise_speakers(x_all, all_speakers, prior, warmup), y_all, params, weighting)
        return Model.from_estimator(
            est,
            feature_set=feature_set,
            feature_names=feature_names,
            prior_mean=prior[0],
            prior_var=prior[1],
            speaker_normalised=True,
            warmup=warmup,
            output_prior=y.mean(axis=0) if adapt_outputs else None,
            extra_meta=extra_meta,
        )
    if adapt_outputs:
        raise ValueError("output adaptation needs speaker adaptation")
    est = _fit(x_all, y_all, params, weighting)
    return Model.from_estimator(
        est, feature_set=feature_set, feature_names=feature_names, extra_meta=extra_meta
    )


RAVDESS_NOTICE = {
    "license": "CC BY-NC-SA 4.0 (https://creativecommons.org/licenses/by-nc-sa/4.0/): this model "
    "is trained on RAVDESS and carries its license; non-commercial use, share alike, "
    "with attribution. The emomorph code is GPL-3.0-or-later.",
    "attribution": "Livingstone S. R., Russo F. A. (2018). The Ryerson Audio-Visual Database of "
    "Emotional Speech and Song (RAVDESS). PLoS ONE 13(5): e0196391. "
    "doi:10.1371/journal.pone.0196391. Data: doi:10.5281/zenodo.1188976.",
}


def augmentation_meta(augmented: Sequence[AugmentedFeatures]) -> dict[str, Any]:
    """What a model records of its training copies."""
    return {
        "copies": [aug.to_json() for aug, _ in augmented],
        "normalisation": AUGMENTATION_NORMALISATION,
        "labels": "each copy has its source file's labels",
        "rows": [int((~np.isnan(c).any(axis=1)).sum()) for _, c in augmented],
    }


def grid_by_name(name: str) -> dict[str, tuple[float, ...]]:
    """``full`` (:data:`DEFAULT_GRID`) or ``quick`` (:data:`QUICK_GRID`)."""
    grids = {"full": DEFAULT_GRID, "quick": QUICK_GRID}
    if name not in grids:
        raise ValueError(f"unknown grid {name!r}; use one of {', '.join(grids)}")
    return grids[name]


def train_from_features(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    *,
    feature_set: str,
    feature_names: Sequence[str],
    adapt: bool,
    grid: dict[str, tuple[float, ...]] = DEFAULT_GRID,
    nested: bool = False,
    warmup: float = DEFAULT_WARMUP,
    weighting: str = DEFAULT_WEIGHTING,
    adapt_outputs: bool | None = None,
    augmented: Sequence[AugmentedFeatures] = (),
    progress: Progress | None = None,
    extra_meta: dict[str, Any] | None = None,
) -> Model:
    """Search hyperparameters with ``GroupKFold`` by speaker, then fit on every row (with the
    ``augmented`` copies in every training part, scored on originals only).

    With ``nested`` the metrics of a nested cross-validation (tuned model on unseen speakers) go
    into the model's ``cv_metrics``; otherwise the best grid-search scores.
    """
    n_grid = len(_grid(grid))
    steps_search = n_grid * min(5, len(set(speakers)))
    steps_nested = 5 * n_grid * 4 if nested else 0
    total = steps_search + steps_nested

    def stage(offset: int, size: int) -> Progress:
        def report(done: int, n: int) -> None:
            if progress is not None:
                progress(offset + round(done * size / max(n, 1)), total)

        return report

    cv_metrics: dict[str, Any] = {}
    if nested:
        result = nested_cv(
            x,
            y,
            speakers,
            adapt=adapt,
            grid=grid,
            warmup=warmup,
            weighting=weighting,
            adapt_outputs=adapt_outputs,
            augmented=augmented,
            progress=stage(0, steps_nested),
        )
        adapted = (
            "; online adaptation of test speakers' features and outputs"
            if adapt and adapt_outputs is not False
            else "; online adaptation of test speakers' features"
            if adapt
            else ""
        )
        copies = (
            "; training parts augmented with transformed copies, scored on original files only"
            if augmented
            else ""
        )
        cv_metrics = {
            "protocol": "nested GroupKFold by speaker: outer 5, inner 4" + adapted + copies,
            **result.to_json(),
        }
    x_all, y_all, all_speakers, original = with_copies(x, y, speakers, [c for _, c in augmented])
    if adapt:
        prior = population_prior(x, speakers)
        x_search = normalise_speakers(x_all, all_speakers, prior, warmup)
    else:
        x_search = x_all
    params, results = grid_search(
        x_search,
        y_all,
        all_speakers,
        grid=grid,
        weighting=weighting,
        scored=original,
        progress=stage(steps_nested, steps_search),
    )
    best = max(results, key=lambda r: (round(r["mean_r"], 4), -r["mean_rmse"]))
    cv_metrics["grid_search"] = {
        "protocol": "GroupKFold by speaker, 5 folds",
        "best_mean_r": round(best["mean_r"], 4),
        "best_mean_rmse": round(best["mean_rmse"], 4),
    }
    meta = {"cv_metrics": cv_metrics, **(extra_meta or {})}
    return train_model(
        x,
        y,
        speakers,
        feature_set=feature_set,
        feature_names=feature_names,
        adapt=adapt,
        params=params,
        warmup=warmup,
        weighting=weighting,
        adapt_outputs=adapt_outputs,
        augmented=augmented,
        extra_meta=meta,
    )


def grouped_cv_fixed(
    x: FloatArray,
    y: FloatArray,
    speakers: Sequence[str],
    *,
    adapt: bool,
    params: dict[str, float],
    warmup: float = DEFAULT_WARMUP,
    n_splits: int = 5,
    weighting: str = DEFAULT_WEIGHTING,
    adapt_outputs: bool | None = None,
    augmented: Sequence[AugmentedFeatures] = (),
) -> CVResult:
    """``GroupKFold`` by speaker with fixed hyperparameters (a model's recipe, re-fitted per
    fold); test speakers adapted online when ``adapt``."""
    return nested_cv(
        x,
        y,
        speakers,
        adapt=adapt,
        grid={k: (v,) for k, v in params.items()},
        outer_splits=n_splits,
        warmup=warmup,
        weighting=weighting,
        adapt_outputs=adapt_outputs,
        augmented=augmented,
    )
