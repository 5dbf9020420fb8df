"""Several corpora: speaker- and corpus-aware folds, the normalisation prior, the recipe's fits,
nested cross-validation, leave-one-corpus-out, and the calibration and confidence tables.

Rules this file keeps:

- A speaker is in one fold only, and the folds are made per corpus: RAVDESS actors go into
  ``GroupKFold`` folds of the RAVDESS rows alone (so its test folds are those of a RAVDESS-only
  run), nEMO speakers into folds of the nEMO rows alone; fold ``i`` is the union. Every outer
  test part then holds speakers of both corpora (while a corpus has speakers left).
- Per-speaker normalisation works online and needs no corpus name: every speaker, in training or
  live, is z-scored against their own running statistics, shrunk towards one population prior
  (:mod:`predictor.adapt`). Training speakers are normalised with all their files, so a corpus's
  recording chain and language (a constant offset of its speakers' features) is removed with the
  speaker. The prior itself is corpus-balanced: the mean over corpora of each corpus's mean of its
  speakers' means (likewise the variances), so six nEMO speakers weigh as much as twenty RAVDESS
  actors in where a new voice starts. The centre of output adaptation is the mean over corpora of
  each corpus's mean labels.
- Test speakers are adapted online (their files in a fixed shuffled order), as the bridge does;
  "no adaptation" predicts the same fitted models' outputs with the prior alone.
- The hyperparameter search, the calibration and the confidence are fitted inside the training
  part only: the search's inner folds (grouped the same way) give out-of-fold predictions of
  inner validation speakers, adapted online; the best candidate's are what the calibration and
  confidence tables are fitted on. Scores: the mean over corpora of each corpus's mean Pearson r
  (ties: RMSE), so a corpus cannot win by its size.
- Augmented copies (:mod:`predictor.augment`) of training speakers join training parts only.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.adapt import DEFAULT_WARMUP
from predictor.calibration import (
    all_right,
    calibrate,
    calibration_error,
    confidence,
    density_score,
    fit_calibration,
    fit_confidence,
)
from predictor.model import Model
from predictor.train import (
    DEFAULT_WEIGHTING,
    normalise_speakers,
    online_adapt_outputs,
    online_normalise,
    with_copies,
)
from schemas import EMOTIONS

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]
Progress = Callable[[int, int], None]
Folds = list[tuple[IntArray, IntArray]]


@dataclass(frozen=True)
class Rows:
    """Original rows of one or more corpora with their aligned augmented copies.

    Attributes:
        x: features ``(n, n_features)``.
        y: labels ``(n, 5)``.
        speakers: corpus-qualified speaker per row.
        corpora: corpus per row.
        copies: feature rows of each transformed copy, aligned with ``x`` (NaN: no copy; a
            corpus without copies has NaN rows).
    """

    x: FloatArray
    y: FloatArray
    speakers: tuple[str, ...]
    corpora: tuple[str, ...]
    copies: tuple[FloatArray, ...] = ()

    def take(self, idx: IntArray) -> Rows:
        """The rows ``idx``."""
        return Rows(
            self.x[idx],
            self.y[idx],
            tuple(self.speakers[i] for i in idx),
            tuple(self.corpora[i] for i in idx),
            tuple(c[idx] for c in self.copies),
        )

    def columns(self, cols: Sequence[int]) -> Rows:
        """The same rows with only the feature columns ``cols``."""
        c = list(cols)
        return Rows(
            self.x[:, c], self.y, self.speakers, self.corpora, tuple(k[:, c] for k in self.copies)
        )

    def without_copies(self) -> Rows:
        """The originals alone."""
        return Rows(self.x, self.y, self.speakers, self.corpora)

    @property
    def corpus_names(self) -> list[str]:
        """Corpora in first-seen order."""
        return list(dict.fromkeys(self.corpora))


@dataclass(frozen=True)
class Recipe:
    """How a model is trained: feature columns, normalisation, weighting, copies, grid."""

    name: str
    grid: dict[str, tuple[float, ...]]
    adapt: bool = True
    weighting: str = DEFAULT_WEIGHTING
    copies: bool = True
    columns: tuple[int, ...] | None = None  # None: every column
    warmup: float = DEFAULT_WARMUP
    #: Weight of each corpus's rows in the fit (each row's C is scaled by it); default 1.
    corpus_weights: tuple[tuple[str, float], ...] = ()


def corpus_folds(speakers: Sequence[str], corpora: Sequence[str], n_splits: int) -> Folds:
    """Train/test index pairs grouped by speaker and made per corpus (see the module rules)."""
    from sklearn.model_selection import GroupKFold

    groups = np.asarray(speakers)
    corp = np.asarray(corpora)
    tests: list[list[IntArray]] = [[] for _ in range(n_splits)]
    for c in dict.fromkeys(corpora):
        rows = np.flatnonzero(corp == c)
        k = min(n_splits, len(set(groups[rows].tolist())))
        if k < 2:
            tests[0].append(rows)
            continue
        for i, (_, te) in enumerate(GroupKFold(n_splits=k).split(rows, groups=groups[rows])):
            tests[i].append(rows[te])
    folds: Folds = []
    everything = np.arange(len(groups))
    for parts in tests:
        if not parts:
            continue
        test = np.sort(np.concatenate(parts))
        folds.append((np.setdiff1d(everything, test), test))
    return folds


def corpus_prior(
    x: FloatArray, speakers: Sequence[str], corpora: Sequence[str]
) -> tuple[FloatArray, FloatArray]:
    """Corpus-balanced population prior: mean over corpora of the corpus's mean speaker mean
    and mean speaker variance."""
    g = np.asarray(speakers)
    corp = np.asarray(corpora)
    means, variances = [], []
    for c in dict.fromkeys(corpora):
        names = sorted(set(g[corp == c].tolist()))
        means.append(np.mean([x[g == s].mean(axis=0) for s in names], axis=0))
        variances.append(np.mean([x[g == s].var(axis=0) for s in names], axis=0))
    return np.mean(means, axis=0), np.mean(variances, axis=0)


def output_centre(y: FloatArray, corpora: Sequence[str]) -> FloatArray:
    """Mean over corpora of each corpus's mean labels (output adaptation's centre; baseline)."""
    corp = np.asarray(corpora)
    return np.asarray(
        np.mean([y[corp == c].mean(axis=0) for c in dict.fromkeys(corpora)], axis=0), np.float64
    )


@dataclass(frozen=True)
class Fitted:
    """One fitted fold model with its normalisation."""

    model: Model
    prior: tuple[FloatArray, FloatArray]
    centre: FloatArray
    adapt: bool
    warmup: float


#: Grid keys ``weight:CORPUS`` search a corpus's row weight beside C, gamma and epsilon.
WEIGHT_KEY = "weight:"


def corpus_weights_of(params: dict[str, float]) -> dict[str, float]:
    """The corpus weights among a candidate's parameters."""
    return {k[len(WEIGHT_KEY) :]: v for k, v in params.items() if k.startswith(WEIGHT_KEY)}


def fit_rows(rows: Rows, recipe: Recipe, params: dict[str, float], **model_kw: Any) -> Fitted:
    """Fit the recipe on ``rows`` (with their copies when the recipe uses them); a row's C is
    scaled by its corpus's weight (the recipe's, or a ``weight:CORPUS`` parameter; speakers are
    ``corpus/name``), relative to the heaviest corpus among the rows."""
    from predictor.estimator import EmotionSVR

    copies = list(rows.copies) if recipe.copies else []
    x_all, y_all, s_all, _ = with_copies(rows.x, rows.y, rows.speakers, copies)
    weights = None
    table = {**dict(recipe.corpus_weights), **corpus_weights_of(params)}
    if table:
        weights = np.array([table.get(s.split("/", 1)[0], 1.0) for s in s_all])
        # Relative weights: the heaviest corpus present keeps C as searched (a corpus trained
        # alone, as in leave-one-corpus-out, is not regularised by its weight in the mix).
        weights /= weights.max()
    prior = corpus_prior(rows.x, rows.speakers, rows.corpora)
    centre = output_centre(rows.y, rows.corpora)
    x_fit = normalise_speakers(x_all, s_all, prior, recipe.warmup) if recipe.adapt else x_all
    est = EmotionSVR(
        C=params["C"],
        gamma=params["gamma"],
        epsilon=params["epsilon"],
        feature_weighting=recipe.weighting,
    ).fit(x_fit, y_all, sample_weight=weights)
    n = rows.x.shape[1]
    model = Model.from_estimator(
        est,
        feature_set=model_kw.pop("feature_set", "crossval"),
        feature_names=model_kw.pop("feature_names", [f"f{i}" for i in range(n)]),
        prior_mean=prior[0] if recipe.adapt else None,
        prior_var=prior[1] if recipe.adapt else None,
        speaker_normalised=recipe.adapt,
        warmup=recipe.warmup if recipe.adapt else 0.0,
        output_prior=centre if recipe.adapt else None,
        **model_kw,
    )
    return Fitted(model, prior, centre, recipe.adapt, recipe.warmup)


@dataclass(frozen=True)
class Predicted:
    """Predictions of test rows: adapted online (``adapted``) and with the prior alone
    (``plain``), uncalibrated, and the mean kernel value of each row (adapted inputs)."""

    adapted: FloatArray
    plain: FloatArray
    density: FloatArray


def predict_fold(fitted: Fitted, rows: Rows) -> Predicted:
    """Predict test rows as the bridge would (see :class:`Predicted`)."""
    m = fitted.model
    if not fitted.adapt:
        y, d = m.predict_with_density(m.standardise(rows.x))
        return Predicted(y, y, d)
    z_on = online_normalise(rows.x, rows.speakers, fitted.prior, fitted.warmup)
    y_on, density = m.predict_with_density(m.standardise(z_on))
    adapted = online_adapt_outputs(y_on, rows.speakers, fitted.centre, fitted.warmup)
    z_prior = (rows.x - fitted.prior[0]) / np.sqrt(np.maximum(fitted.prior[1], 1e-12))
    plain = m.predict_standardised(m.standardise(z_prior))
    return Predicted(adapted, plain, density)


def _grid(grid: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    keys = sorted(grid)
    return [dict(zip(keys, v, strict=True)) for v in itertools.product(*(grid[k] for k in keys))]


def _pearson(p: FloatArray, t: FloatArray) -> float:
    return float(np.corrcoef(p, t)[0, 1]) if p.std() > 0 and t.std() > 0 else 0.0


def balanced_score(
    pred: FloatArray, truth: FloatArray, corpora: Sequence[str]
) -> tuple[float, float]:
    """Mean over corpora of the corpus's mean r over emotions, and likewise the RMSE."""
    corp = np.asarray(corpora)
    rs, rmses = [], []
    for c in dict.fromkeys(corpora):
        rows = corp == c
        p, t = pred[rows], truth[rows]
        rs.append(np.mean([_pearson(p[:, k], t[:, k]) for k in range(t.shape[1])]))
        rmses.append(np.mean(np.sqrt(np.mean((p - t) ** 2, axis=0))))
    return float(np.mean(rs)), float(np.mean(rmses))


@dataclass(frozen=True)
class Search:
    """The chosen hyperparameters, every candidate's score, and the chosen candidate's
    out-of-fold predictions (rows of the searched part, adapted online)."""

    params: dict[str, float]
    scores: list[dict[str, Any]]
    oof: Predicted


def search(
    rows: Rows,
    recipe: Recipe,
    n_splits: int,
    progress: Progress | None = None,
) -> Search:
    """Grid search with corpus folds by speaker, scored on online-adapted validation speakers."""
    folds = corpus_folds(rows.speakers, rows.corpora, n_splits)
    candidates = _grid(recipe.grid)
    best: tuple[tuple[float, float], dict[str, float], Predicted] | None = None
    scores: list[dict[str, Any]] = []
    done = 0
    for params in candidates:
        adapted = np.zeros_like(rows.y)
        plain = np.zeros_like(rows.y)
        density = np.zeros(len(rows.y))
        for train, test in folds:
            fitted = fit_rows(rows.take(train), recipe, params)
            got = predict_fold(fitted, rows.take(test))
            adapted[test], plain[test], density[test] = got.adapted, got.plain, got.density
            done += 1
            if progress is not None:
                progress(done, len(candidates) * len(folds))
        r, rmse = balanced_score(adapted, rows.y, rows.corpora)
        scores.append({"params": params, "mean_r": round(r, 4), "mean_rmse": round(rmse, 4)})
        key = (round(r, 4), -rmse)
        if best is None or key > best[0]:
            best = (key, params, Predicted(adapted, plain, density))
    assert best is not None
    return Search(dict(best[1]), scores, best[2])


@dataclass(frozen=True)
class Tables:
    """Calibration and confidence tables fitted on held-out predictions."""

    calibration: FloatArray
    confidence: FloatArray


def corpus_balance(corpora: Sequence[str]) -> FloatArray:
    """One weight per row, each corpus's rows summing to the same total (mean weight 1)."""
    corp = np.asarray(corpora)
    names = list(dict.fromkeys(corpora))
    w = np.empty(len(corp))
    for c in names:
        rows = corp == c
        w[rows] = len(corp) / (len(names) * rows.sum())
    return w


def fit_tables(oof: Predicted, truth: FloatArray, corpora: Sequence[str]) -> Tables:
    """Calibration of the adapted out-of-fold predictions, then the confidence of the
    calibrated ones; each corpus weighs the same in both (:func:`corpus_balance`), so the
    corpus with more files does not set what a magnitude means."""
    w = corpus_balance(corpora)
    cal = fit_calibration(oof.adapted, truth, w)
    conf = fit_confidence(density_score(oof.density), calibrate(oof.adapted, cal), truth, w)
    return Tables(cal, conf)


@dataclass
class Outcome:
    """Predictions of every evaluated row (outer test parts), aligned with the input rows."""

    truth: FloatArray
    corpora: tuple[str, ...]
    adapted: FloatArray
    plain: FloatArray
    adapted_cal: FloatArray
    plain_cal: FloatArray
    confidence: FloatArray
    baseline: FloatArray
    params: list[dict[str, float]] = field(default_factory=list)
    evaluated: npt.NDArray[np.bool_] | None = None

    @classmethod
    def empty(cls, rows: Rows) -> Outcome:
        """All zeros (filled fold by fold)."""
        z = np.zeros_like(rows.y)
        return cls(
            rows.y,
            rows.corpora,
            z.copy(),
            z.copy(),
            z.copy(),
            z.copy(),
            np.zeros(len(rows.y)),
            z.copy(),
            [],
            np.zeros(len(rows.y), bool),
        )

    def fill(self, test: IntArray, got: Predicted, tables: Tables, baseline: FloatArray) -> None:
        """Store one fold's predictions of its test rows."""
        self.adapted[test] = got.adapted
        self.plain[test] = got.plain
        self.adapted_cal[test] = calibrate(got.adapted, tables.calibration)
        self.plain_cal[test] = calibrate(got.plain, tables.calibration)
        self.confidence[test] = confidence(density_score(got.density), tables.confidence)
        self.baseline[test] = baseline
        assert self.evaluated is not None
        self.evaluated[test] = True

    def report(self) -> dict[str, Any]:
        """Per-corpus (and ``all``) tables: per emotion r, RMSE and calibration error of each
        system, and how well the confidence ranks the sentences."""
        keep = self.evaluated if self.evaluated is not None else np.ones(len(self.truth), bool)
        corp = np.asarray(self.corpora)
        out: dict[str, Any] = {"fold_params": self.params}
        systems = {
            "adapted": self.adapted,
            "adapted_calibrated": self.adapted_cal,
            "plain": self.plain,
            "plain_calibrated": self.plain_cal,
            "mean_predictor": self.baseline,
        }
        for c in ["all", *dict.fromkeys(self.corpora)]:
            rows = keep & ((corp == c) if c != "all" else True)
            if not rows.any():
                continue
            t = self.truth[rows]
            entry: dict[str, Any] = {"files": int(rows.sum())}
            for name, pred in systems.items():
                entry[name] = table(pred[rows], t)
            entry["confidence"] = confidence_report(
                self.confidence[rows], self.adapted_cal[rows], t
            )
            out[c] = entry
        return out


def table(pred: FloatArray, truth: FloatArray) -> dict[str, Any]:
    """Per-emotion Pearson r, RMSE and calibration error, and their means (4 digits)."""
    r = [_pearson(pred[:, k], truth[:, k]) for k in range(truth.shape[1])]
    rmse = [float(np.sqrt(np.mean((pred[:, k] - truth[:, k]) ** 2))) for k in range(truth.shape[1])]
    ece = [calibration_error(pred[:, k], truth[:, k]) for k in range(truth.shape[1])]

    def per(v: list[float]) -> dict[str, float]:
        return {e: round(x, 4) for e, x in zip(EMOTIONS, v, strict=True)}

    return {
        "r": per(r),
        "rmse": per(rmse),
        "ece": per(ece),
        "mean_r": round(float(np.mean(r)), 4),
        "mean_rmse": round(float(np.mean(rmse)), 4),
        "mean_ece": round(float(np.mean(ece)), 4),
    }


def confidence_report(conf: FloatArray, pred: FloatArray, truth: FloatArray) -> dict[str, Any]:
    """Does the confidence mean what it says: its mean against the observed rate of sentences
    with all five magnitudes within the tolerance, the Spearman correlation of confidence with
    the sentence's mean absolute error, and that error in the lowest, middle and highest third
    of confidence."""
    from scipy.stats import spearmanr

    err = np.abs(pred - truth).mean(axis=1)
    right = all_right(pred, truth)
    order = np.argsort(conf, kind="stable")
    thirds = np.array_split(order, 3)
    rho = float(spearmanr(conf, err).statistic) if conf.std() > 0 else 0.0
    return {
        "mean_confidence": round(float(conf.mean()), 4),
        "rate_all_within_tolerance": round(float(right.mean()), 4),
        "spearman_confidence_vs_mae": round(rho, 4),
        "mae_by_confidence_third": [round(float(err[t].mean()), 4) for t in thirds],
        "right_rate_by_confidence_third": [round(float(right[t].mean()), 4) for t in thirds],
    }


def nested(
    rows: Rows,
    recipe: Recipe,
    *,
    outer: int = 5,
    inner: int = 4,
    only_folds: Sequence[int] | None = None,
    progress: Progress | None = None,
) -> Outcome:
    """Nested cross-validation with corpus folds by speaker (see the module rules).

    ``only_folds`` evaluates some outer folds only (screening).
    """
    data = rows if recipe.columns is None else rows.columns(recipe.columns)
    folds = corpus_folds(data.speakers, data.corpora, outer)
    result = Outcome.empty(data)
    picked = [i for i in range(len(folds)) if only_folds is None or i in only_folds]
    for step, i in enumerate(picked):
        train, test = folds[i]
        part = data.take(train)

        def fold_progress(done: int, total: int, step: int = step) -> None:
            if progress is not None:
                progress(step * total + done, len(picked) * total)

        found = search(part, recipe, inner, fold_progress)
        tables = fit_tables(found.oof, part.y, part.corpora)
        fitted = fit_rows(part, recipe, found.params)
        result.params.append(found.params)
        result.fill(test, predict_fold(fitted, data.take(test)), tables, fitted.centre)
    return result


def across_corpora(
    rows: Rows,
    recipe: Recipe,
    train_corpus: str,
    test_corpus: str,
    *,
    inner: int = 4,
    progress: Progress | None = None,
) -> Outcome:
    """Leave one corpus out: search, tables and fit on ``train_corpus``, evaluate on
    ``test_corpus`` (adapted online as live)."""
    data = rows if recipe.columns is None else rows.columns(recipe.columns)
    corp = np.asarray(data.corpora)
    train = np.flatnonzero(corp == train_corpus)
    test = np.flatnonzero(corp == test_corpus)
    part = data.take(train)
    found = search(part, recipe, inner, progress)
    tables = fit_tables(found.oof, part.y, part.corpora)
    fitted = fit_rows(part, recipe, found.params)
    result = Outcome.empty(data)
    result.params.append(found.params)
    result.fill(test, predict_fold(fitted, data.take(test)), tables, fitted.centre)
    return result


def train(
    rows: Rows,
    recipe: Recipe,
    *,
    feature_set: str,
    feature_names: Sequence[str],
    nested_cv: bool = False,
    search_splits: int = 5,
    progress: Progress | None = None,
    extra_meta: dict[str, Any] | None = None,
) -> tuple[Model, Outcome | None]:
    """The recipe's model of all ``rows``: search with corpus folds by speaker, calibration and
    confidence tables from the search's out-of-fold predictions, a fit on every row (and copy).

    With ``nested_cv`` a nested cross-validation first (outer 5, inner 4) measures the recipe on
    unseen speakers; its per-corpus report goes into the model's ``cv_metrics``.

    Returns:
        The model, and the nested outcome (``None`` without ``nested_cv``).
    """
    data = rows if recipe.columns is None else rows.columns(recipe.columns)
    outcome = nested(data, Recipe(**{**recipe.__dict__, "columns": None})) if nested_cv else None
    found = search(data, recipe, search_splits, progress)
    tables = fit_tables(found.oof, data.y, data.corpora)
    cv: dict[str, Any] = {
        "grid_search": {
            "protocol": f"corpus folds by speaker, {search_splits}; validation speakers adapted "
            "online; score: mean over corpora of the mean r",
            "scores": found.scores,
        }
    }
    if outcome is not None:
        cv["protocol"] = (
            "nested, corpus folds by speaker: outer 5, inner 4; test speakers adapted online "
            "(features and outputs); calibration and confidence fitted on inner out-of-fold "
            "predictions"
        )
        cv.update(outcome.report())
    fitted = fit_rows(
        data,
        recipe,
        found.params,
        feature_set=feature_set,
        feature_names=list(feature_names),
        calibration=tables.calibration,
        confidence=tables.confidence,
        extra_meta={
            "cv_metrics": cv,
            "corpus_weights": {**dict(recipe.corpus_weights), **corpus_weights_of(found.params)},
            **(extra_meta or {}),
        },
    )
    return fitted.model, outcome
