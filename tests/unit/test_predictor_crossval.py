"""Several corpora: manifests, corpus folds, the corpus-balanced prior, calibration, confidence."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictor.calibration import (
    CALIBRATION_POINTS,
    calibrate,
    calibration_error,
    confidence,
    fit_calibration,
    fit_confidence,
    identity_calibration,
)
from predictor.corpus import ManifestError, read_manifest, read_manifests
from predictor.crossval import (
    Predicted,
    Recipe,
    Rows,
    corpus_balance,
    corpus_folds,
    corpus_prior,
    fit_rows,
    fit_tables,
    nested,
    output_centre,
    train,
)
from predictor.model import load_model
from schemas import EMOTIONS


def _manifest(folder: Path, rows: list[str], header: str) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "labels.csv"
    p.write_text(header + "\n" + "\n".join(rows) + "\n", encoding="utf-8")
    return p


def test_manifests_join_with_corpus_names_and_unlabelled_intensity(tmp_path: Path) -> None:
    """Two manifests join in order; speakers are qualified by the corpus (the folder name, or
    the corpus column); an unlabelled intensity scores its emotion 1.0, neutral 0."""
    a = _manifest(
        tmp_path / "ravdess",
        ["a.flac,1,angry,normal", "b.flac,1,disgust,strong", "c.flac,2,fearful,strong"],
        "path,actor,emotion,intensity",
    )
    b = _manifest(
        tmp_path / "other",
        ["d.flac,1,happy,unknown,nemo", "e.flac,1,neutral,unknown,nemo"],
        "path,speaker,emotion,intensity,corpus",
    )
    m = read_manifests([a, b])
    assert m.corpora == ("ravdess", "ravdess", "nemo", "nemo")
    assert m.speakers == ("ravdess/1", "ravdess/2", "nemo/1", "nemo/1")
    assert m.targets[0, EMOTIONS.index("angry")] == 0.5
    assert m.targets[1, EMOTIONS.index("afraid")] == 1.0
    assert m.targets[2, EMOTIONS.index("happy")] == 1.0
    assert m.targets[3].sum() == 0.0
    assert m.subset(np.array([False, True, True, False])).speakers == ("ravdess/2", "nemo/1")
    bad = _manifest(tmp_path / "bad", ["x.flac,1,happy,loud"], "path,speaker,emotion,intensity")
    with pytest.raises(ManifestError, match="line 2"):
        read_manifest(bad)


def _rows(seed: int = 0, copies: bool = True) -> Rows:
    """Two corpora of 5 and 3 speakers; emotions push one feature each; a voice offset per
    speaker and a recording offset per corpus."""
    rng = np.random.default_rng(seed)
    per, names = 24, [("a", 5), ("b", 3)]
    speakers = [f"{c}/{i}" for c, n in names for i in range(n) for _ in range(per)]
    corpora = [s.split("/")[0] for s in speakers]
    n = len(speakers)
    x = rng.normal(size=(n, 6))
    y = np.zeros((n, 5))
    label = rng.integers(0, 6, n)
    for i, k in enumerate(label):
        if k < 5:
            y[i, k] = 1.0 if corpora[i] == "b" else rng.choice([0.5, 1.0])
            x[i, k] += 2.0 * y[i, k]
    voice = {s: rng.normal(0, 1.5, 6) for s in dict.fromkeys(speakers)}
    x += np.array([voice[s] for s in speakers]) + np.where(np.array(corpora)[:, None] == "b", 3, 0)
    copy = np.where(np.array(corpora)[:, None] == "a", x + rng.normal(0, 0.2, x.shape), np.nan)
    return Rows(x, y, tuple(speakers), tuple(corpora), (copy,) if copies else ())


def test_corpus_folds_split_each_corpus_by_speaker() -> None:
    """Every fold tests speakers of each corpus that has speakers left; no speaker on both
    sides; every row tested once."""
    rows = _rows()
    folds = corpus_folds(rows.speakers, rows.corpora, 4)
    assert len(folds) == 4
    tested = np.concatenate([te for _, te in folds])
    assert sorted(tested.tolist()) == list(range(len(rows.y)))
    sp = np.asarray(rows.speakers)
    for i, (tr, te) in enumerate(folds):
        assert not set(sp[tr]) & set(sp[te])
        corpora = {s.split("/")[0] for s in sp[te]}
        assert corpora == ({"a", "b"} if i < 3 else {"a"})


def test_prior_and_centre_weigh_corpora_equally() -> None:
    """The prior is the mean over corpora (not over rows or speakers) of speaker means."""
    rows = _rows()
    mean, var = corpus_prior(rows.x, rows.speakers, rows.corpora)
    sp, co = np.asarray(rows.speakers), np.asarray(rows.corpora)
    per_corpus = [
        np.mean([rows.x[sp == s].mean(axis=0) for s in sorted(set(sp[co == c]))], axis=0)
        for c in ("a", "b")
    ]
    assert np.allclose(mean, np.mean(per_corpus, axis=0))
    assert (var > 0).all()
    centre = output_centre(rows.y, rows.corpora)
    assert np.allclose(centre, (rows.y[co == "a"].mean(0) + rows.y[co == "b"].mean(0)) / 2)


def test_calibration_is_monotone_and_removes_a_bias() -> None:
    """An isotonic table fitted on biased predictions maps them back near the labels: lower
    calibration error and RMSE; the identity table changes nothing."""
    rng = np.random.default_rng(1)
    truth = rng.choice([0.0, 0.5, 1.0], size=(600, 5))
    pred = np.clip(0.2 + 0.5 * truth + rng.normal(0, 0.1, truth.shape), 0, 1)
    table = fit_calibration(pred[:300], truth[:300])
    assert table.shape == (5, CALIBRATION_POINTS)
    assert (np.diff(table, axis=1) >= 0).all()
    fixed = calibrate(pred[300:], table)
    for k in range(5):
        assert calibration_error(fixed[:, k], truth[300:, k]) < calibration_error(
            pred[300:, k], truth[300:, k]
        )
    assert np.sqrt(np.mean((fixed - truth[300:]) ** 2)) < np.sqrt(
        np.mean((pred[300:] - truth[300:]) ** 2)
    )
    assert np.allclose(calibrate(pred, identity_calibration(5)), pred)
    assert calibration_error(truth[:, 0], truth[:, 0]) == 0.0


def test_tables_weigh_each_corpus_the_same() -> None:
    """A big corpus whose predictions run high and a small one whose run low: fitted with the
    rows as they come the calibration follows the big one; corpus-balanced, each corpus weighs
    what the other does, whatever its size."""
    rng = np.random.default_rng(4)
    big, small = 900, 100
    truth = rng.choice([0.0, 1.0], size=(big + small, 5))
    # The big corpus predicts its 0s at 0.5 and 1s at 0.9; the small one its 0s at 0.1, 1s 0.5.
    pred = np.r_[np.full(big, 0.5), np.full(small, 0.1)][:, None] + 0.4 * truth
    corpora = ("big",) * big + ("small",) * small
    w = corpus_balance(corpora)
    assert np.isclose(w[:big].sum(), w[big:].sum()) and np.isclose(w.mean(), 1.0)
    plain = fit_calibration(pred, truth)
    balanced = fit_tables(Predicted(pred, pred, np.ones(len(pred))), truth, corpora).calibration
    at = {p: round(p * (CALIBRATION_POINTS - 1)) for p in (0.1, 0.5, 0.9)}
    for table in (plain, balanced):
        assert table[0, at[0.1]] == pytest.approx(0.0) and table[0, at[0.9]] == pytest.approx(1.0)
    # At 0.5 the big corpus's 0s meet the small one's 1s, nine to one in rows.
    share = truth[big:, 0].sum() / (truth[big:, 0].sum() + big - truth[:big, 0].sum())
    assert plain[0, at[0.5]] == pytest.approx(share)
    small_ones = truth[big:, 0].sum() * w[-1]
    assert balanced[0, at[0.5]] == pytest.approx(
        small_ones / (small_ones + (big - truth[:big, 0].sum()) * w[0])
    )
    assert balanced[0, at[0.5]] > 3 * plain[0, at[0.5]]


def test_corpus_weights_are_relative_to_the_heaviest_corpus() -> None:
    """A corpus weight scales its rows against the others; a corpus trained alone is fitted as
    if unweighted (leave-one-corpus-out is not regularised by the weight it has in the mix)."""
    rows = _rows()
    alone = rows.take(np.flatnonzero(np.asarray(rows.corpora) == "b"))
    params = {"C": 1.0, "gamma": 0.1, "epsilon": 0.1}
    plain = Recipe("t", {}, copies=False)
    weighted = Recipe("t", {}, copies=False, corpus_weights=(("b", 0.3),))
    z = alone.x[:5]
    one = fit_rows(alone, plain, params).model
    two = fit_rows(alone, weighted, params).model
    assert np.allclose(
        one.predict_standardised(one.standardise(z)),
        two.predict_standardised(two.standardise(z)),
        atol=1e-9,
    )
    mixed = fit_rows(rows, weighted, params).model
    assert not np.array_equal(
        mixed.predict_standardised(mixed.standardise(z)),
        fit_rows(rows, plain, params).model.predict_standardised(mixed.standardise(z)),
    )


def test_confidence_rises_with_the_score_where_errors_fall() -> None:
    """Where a higher score means smaller errors, the fitted confidence rises with the score,
    stays in 0..1, and matches the observed rate of all-right sentences."""
    rng = np.random.default_rng(2)
    score = rng.uniform(-3, 0, 2000)
    truth = rng.choice([0.0, 1.0], size=(2000, 5))
    noise = rng.normal(0, 1, truth.shape) * (0.05 + 0.2 * (-score[:, None]) / 3)
    pred = np.clip(truth + noise, 0, 1)
    table = fit_confidence(score, pred, truth)
    c = confidence(np.array([-3.0, -1.5, 0.0, 5.0]), table)
    assert (np.diff(c) >= 0).all() and c[0] < c[2] and c.min() >= 0 and c.max() <= 1
    right = (np.abs(pred - truth) <= 0.25).all(axis=1)
    assert abs(confidence(score, table).mean() - right.mean()) < 0.02


def test_nested_and_train_on_two_corpora(tmp_path: Path) -> None:
    """Nested CV on two corpora reports each corpus and the mean predictor; the trained model
    carries calibration and confidence, saves, loads and predicts the same."""
    rows = _rows()
    recipe = Recipe("t", {"C": (1.0,), "gamma": (0.1,), "epsilon": (0.1,)})
    report = nested(rows, recipe, outer=3, inner=2).report()
    for corpus in ("all", "a", "b"):
        entry = report[corpus]
        assert entry["adapted"]["mean_r"] > entry["mean_predictor"]["mean_r"] + 0.2
        assert set(entry["adapted_calibrated"]["ece"]) == set(EMOTIONS)
        assert 0.0 <= entry["confidence"]["mean_confidence"] <= 1.0
    model, outcome = train(
        rows, recipe, feature_set="t", feature_names=[f"f{i}" for i in range(6)], search_splits=3
    )
    assert outcome is None
    assert model.has_confidence and model.meta["calibrated"]
    assert model.meta["format_version"] == 3
    model.save(tmp_path / "m")
    again = load_model(tmp_path / "m")
    z = again.standardise(rows.x[:4])
    y1, d1 = model.predict_with_density(z)
    y2, d2 = again.predict_with_density(z)
    assert np.array_equal(y1, y2) and np.array_equal(d1, d2)
    conf = again.confidence(d2)
    assert conf is not None and ((conf >= 0) & (conf <= 1)).all()


def test_training_twice_gives_the_same_bytes(tmp_path: Path) -> None:
    """The recipe is deterministic: two trainings on the same rows write identical files."""
    rows = _rows(seed=3)
    recipe = Recipe("t", {"C": (1.0,), "gamma": (0.1,), "epsilon": (0.1,)})
    names = [f"f{i}" for i in range(6)]
    for stem in ("one", "two"):
        model, _ = train(rows, recipe, feature_set="t", feature_names=names, search_splits=3)
        model.save(tmp_path / stem)
    for ext in (".npz", ".json"):
        one = (tmp_path / f"one{ext}").read_bytes()
        assert one == (tmp_path / f"two{ext}").read_bytes()
