"""Augmented training copies in the training protocol (small synthetic data, fast)."""

from __future__ import annotations

import numpy as np
import pytest

from predictor.augment import Augmentation
from predictor.train import grid_search, nested_cv, train_model, with_copies

PARAMS = {"C": 1.0, "gamma": 0.2, "epsilon": 0.05}
GRID: dict[str, tuple[float, ...]] = {k: (v,) for k, v in PARAMS.items()}


def _data(n_speakers: int = 5, per: int = 12) -> tuple[np.ndarray, np.ndarray, list[str]]:
    rng = np.random.default_rng(3)
    y = np.zeros((n_speakers * per, 5))
    y[np.arange(len(y)), rng.integers(0, 5, len(y))] = rng.choice([0.5, 1.0], len(y))
    offsets = np.repeat(rng.normal(0, 2, (n_speakers, 4)), per, axis=0)  # voice per speaker
    x = np.hstack([y[:, :4] * 2 + offsets, rng.normal(size=(len(y), 2))])
    return x, y, [f"s{i // per}" for i in range(len(y))]


def test_with_copies_keeps_labels_speakers_and_drops_nan_rows() -> None:
    x, y, spk = _data()
    copy = x + 0.1
    copy[3] = np.nan
    xa, ya, sa, original = with_copies(x, y, spk, [copy])
    n = len(x)
    assert xa.shape == (2 * n - 1, x.shape[1])
    assert np.array_equal(xa[:n], x) and np.array_equal(xa[n:], np.delete(copy, 3, axis=0))
    assert np.array_equal(ya[n:], np.delete(y, 3, axis=0))
    assert sa[:n] == spk and sa[n:] == spk[:3] + spk[4:]
    assert original.sum() == n and original[:n].all()
    with pytest.raises(ValueError, match="do not match"):
        with_copies(x, y, spk, [copy[:-1]])


def test_grid_search_scores_only_the_marked_rows() -> None:
    """Unscored copies with wrong labels still train but never enter the score."""
    x, y, spk = _data()
    xa, ya, sa, original = with_copies(x, y, spk, [x])
    ya_wrong = ya.copy()
    ya_wrong[~original] = 1.0 - ya_wrong[~original]
    _, right = grid_search(xa, ya, sa, grid=GRID, scored=original)
    _, wrong = grid_search(xa, ya_wrong, sa, grid=GRID, scored=original)
    _, wrong_all = grid_search(xa, ya_wrong, sa, grid=GRID)
    assert right[0]["mean_r"] > wrong[0]["mean_r"]  # the wrong copies trained
    assert wrong_all[0]["mean_r"] != wrong[0]["mean_r"]  # and are left out of the score


def test_nested_cv_with_copies_scores_the_original_rows() -> None:
    """Copies change the models, not the evaluation set: the baseline (training-fold means of
    the same labels) is unchanged, the model's figures are not."""
    x, y, spk = _data()
    rng = np.random.default_rng(5)
    copies = [(Augmentation("speed", 1.1), x + rng.normal(0, 0.5, x.shape))]
    plain = nested_cv(x, y, spk, adapt=True, grid=GRID, inner_splits=2)
    aug = nested_cv(x, y, spk, adapt=True, grid=GRID, inner_splits=2, augmented=copies)
    assert aug.baseline == plain.baseline
    assert aug.model != plain.model
    assert all(np.isfinite(aug.model.r)) and all(0 <= v <= 1 for v in aug.model.rmse)


def test_train_model_records_the_copies() -> None:
    x, y, spk = _data()
    aug = Augmentation("gender", 1.1, 1.1)
    copy = x * 1.05
    copy[0] = np.nan
    model = train_model(
        x,
        y,
        spk,
        feature_set="extended",
        feature_names=[f"f{i}" for i in range(x.shape[1])],
        adapt=True,
        params=PARAMS,
        augmented=[(aug, copy)],
    )
    meta = model.meta["augmentation"]
    assert meta["copies"] == [{"kind": "gender", "factor": 1.1, "pitch_factor": 1.1}]
    assert meta["rows"] == [len(x) - 1]
    assert meta["normalisation"] == "pooled with the speaker's own files"
    # the prior stays the originals' (live speakers are real voices)
    assert np.allclose(
        model.arrays["prior_mean"],
        np.mean([x[np.asarray(spk) == s].mean(0) for s in sorted(set(spk))], axis=0),
    )
