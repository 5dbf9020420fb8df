"""Per-speaker online normalisation: running statistics, warm-up, JSON state."""

from __future__ import annotations

import json

import numpy as np
import pytest

from predictor.adapt import RunningStats, SpeakerAdapter

NAMES = ("a", "b", "c")


def test_running_stats_equal_batch_statistics() -> None:
    """Welford updates in chunks give numpy's mean and variance."""
    x = np.random.default_rng(0).normal(3, 2, size=(50, 3))
    s = RunningStats.empty(3)
    s.update(x[:7])
    s.update(x[7:])
    np.testing.assert_allclose(s.mean, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(s.variance, x.var(axis=0), rtol=1e-12)


def test_warm_up_starts_at_the_prior_and_moves_to_the_speaker() -> None:
    """Unseen speakers are normalised by the prior; after many sentences by their own stats."""
    prior_mean, prior_var = np.zeros(3), np.ones(3)
    ad = SpeakerAdapter(NAMES, warmup=10)
    row = np.array([[5.0, 5.0, 5.0]])
    np.testing.assert_allclose(ad.normalise("new", row, prior_mean, prior_var), row)
    x = np.random.default_rng(1).normal(5, 0.5, size=(2000, 3))
    ad.update("s", x)
    z = ad.normalise("s", x, prior_mean, prior_var)
    assert np.abs(z.mean(axis=0)).max() < 0.1  # 10 prior pseudo-counts of 2010 remain
    assert np.abs(z.std(axis=0) - 1).max() < 0.1


def test_speakers_are_independent() -> None:
    """Updating one speaker leaves another untouched."""
    ad = SpeakerAdapter(NAMES)
    ad.update("x", np.ones((4, 3)))
    assert ad.stats("y").count == 0
    assert ad.stats("x").count == 4


def test_json_round_trip_and_bad_state() -> None:
    """State survives JSON; a state of another shape is a ValueError."""
    ad = SpeakerAdapter(NAMES, warmup=4)
    ad.update("x", np.random.default_rng(2).normal(size=(9, 3)))
    back = SpeakerAdapter.from_json(json.loads(json.dumps(ad.to_json())))
    np.testing.assert_allclose(back.stats("x").mean, ad.stats("x").mean)
    assert back.warmup == 4
    assert back.stats("x").count == 9
    state = ad.to_json()
    state["speakers"]["x"]["mean"] = [1.0]
    with pytest.raises(ValueError, match="inconsistent"):
        SpeakerAdapter.from_json(state)
    with pytest.raises(ValueError, match="not an adapter state"):
        SpeakerAdapter.from_json({"version": 1})


def test_output_adaptation_recentres_a_biased_speaker() -> None:
    """Outputs start unchanged (warm-up) and a speaker's constant bias is removed over time;
    the state keeps the output statistics through JSON, and old (version 1) states load."""
    prior = np.array([0.1, 0.1, 0.1, 0.1, 0.1])
    ad = SpeakerAdapter(NAMES, warmup=10)
    first = ad.adapt_outputs("s", np.array([[0.1, 0.4, 0.1, 0.1, 0.1]]), prior)
    # One of 11 weights is the speaker's: sad moves down by (0.4 - 0.1) / 11.
    np.testing.assert_allclose(first[0], [0.1, 0.4 - 0.3 / 11, 0.1, 0.1, 0.1])
    biased = np.tile([0.1, 0.4, 0.1, 0.1, 0.1], (300, 1))
    late = ad.adapt_outputs("s", biased, prior)
    assert abs(late[-1, 1] - 0.1) < 0.02
    assert ad.adapt_outputs("other", biased[:1], prior)[0, 1] > 0.35  # speakers independent
    back = SpeakerAdapter.from_json(json.loads(json.dumps(ad.to_json())))
    assert back.outputs["s"].count == 301
    old = ad.to_json()
    old["version"] = 1
    del old["outputs"]
    assert SpeakerAdapter.from_json(old).outputs == {}
    ad.reset("s")
    assert "s" not in ad.outputs
