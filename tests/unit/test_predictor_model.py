"""The estimator contract, numpy inference, and the pickle-free model file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sklearn.utils.estimator_checks import parametrize_with_checks

from predictor import ModelFileError, load_default_model, load_model
from predictor.augment import DEFAULT_AUGMENTATIONS, augmentations_from_meta
from predictor.estimator import EmotionSVR
from predictor.features import EXTENDED_FEATURES, PAPER_FEATURES
from predictor.model import ARRAYS_V1, FORMAT_VERSION, Model, _sha256
from schemas import EMOTIONS

#: The checks scikit-learn itself expects its SVR to fail (libsvm's sample weights scale C;
#: the solver's tolerance makes them only nearly equivalent to repeating rows).
SVR_EXPECTED_FAILURES = {
    "check_sample_weight_equivalence_on_dense_data": "libsvm: weights only nearly equal repeats",
    "check_sample_weight_equivalence_on_sparse_data": "libsvm: weights only nearly equal repeats",
}


@parametrize_with_checks(
    [
        EmotionSVR(),
        EmotionSVR(C=3.0, gamma=0.05, epsilon=0.05),
        EmotionSVR(feature_weighting="relevance"),
    ],
    expected_failed_checks=lambda _: SVR_EXPECTED_FAILURES,
)
def test_sklearn_estimator_contract(estimator: EmotionSVR, check: object) -> None:
    """EmotionSVR passes scikit-learn's estimator checks."""
    check(estimator)  # type: ignore[operator]


def _data(n: int = 120, d: int = 33, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(n, d)) * rng.uniform(0.1, 50, size=d) + rng.uniform(-100, 100, size=d)
    y = np.clip(0.5 + 0.3 * np.tanh(x[:, :5] / x[:, :5].std(axis=0)), 0, 1)
    return x, y


@pytest.fixture(scope="module")
def fitted() -> tuple[EmotionSVR, Model, np.ndarray]:
    """A small fitted estimator, its exported model and test rows."""
    x, y = _data()
    est = EmotionSVR(C=2.0, gamma=0.02, epsilon=0.05).fit(x, y)
    model = Model.from_estimator(est, feature_set="paper33", feature_names=PAPER_FEATURES)
    return est, model, _data(40, seed=1)[0]


def test_numpy_inference_equals_sklearn(fitted: tuple[EmotionSVR, Model, np.ndarray]) -> None:
    """One shared kernel over the union of support vectors gives sklearn's outputs within 1e-9."""
    est, model, x = fitted
    assert np.abs(model.predict_features(x) - est.predict(x)).max() < 1e-9
    assert model.arrays["dual_coef"].shape == (len(model.arrays["support_vectors"]), 5)


def test_relevance_weighting_exports_exactly(tmp_path: Path) -> None:
    """Relevance weights fold into the exported scales: numpy equals sklearn within 1e-9, and the
    weights follow the features' link to the targets."""
    x, y = _data()
    noise = np.random.default_rng(3).normal(size=(len(x), 4))
    x = np.hstack([x, noise])
    est = EmotionSVR(C=2.0, gamma=0.02, epsilon=0.05, feature_weighting="relevance").fit(x, y)
    w = est.feature_weights_
    assert np.mean(w**2) == pytest.approx(1.0)
    assert w[:5].min() > w[-4:].max()  # y is made from the first five columns
    model = Model.from_estimator(
        est, feature_set="paper33", feature_names=[f"x{i}" for i in range(x.shape[1])]
    )
    assert model.meta["hyperparameters"]["feature_weighting"] == "relevance"
    xt = np.hstack([_data(40, seed=1)[0], np.zeros((40, 4))])
    assert np.abs(model.predict_features(xt) - est.predict(xt)).max() < 1e-9
    model.save(tmp_path / "w")
    assert np.abs(load_model(tmp_path / "w").predict_features(xt) - est.predict(xt)).max() < 1e-9
    with pytest.raises(ValueError, match="feature_weighting"):
        EmotionSVR(feature_weighting="magic").fit(x, y)


def test_version_1_files_still_load(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A version 1 pair (no output_prior) loads, without output adaptation."""
    _, model, x = fitted
    meta = dict(model.meta, format_version=1)
    meta.pop("output_adaptation")
    meta["arrays_sha256"] = _sha256(model.arrays, 1)
    np.savez(tmp_path / "v1.npz", **{k: model.arrays[k] for k in ARRAYS_V1})
    (tmp_path / "v1.json").write_text(json.dumps(meta), encoding="utf-8")
    old = load_model(tmp_path / "v1")
    assert not old.output_adaptation
    np.testing.assert_array_equal(old.predict_features(x), model.predict_features(x))
    meta["output_adaptation"] = True
    (tmp_path / "v1.json").write_text(json.dumps(meta), encoding="utf-8")
    with pytest.raises(ModelFileError, match="version 1 model cannot adapt outputs"):
        load_model(tmp_path / "v1")


def test_outputs_are_clipped_magnitudes(fitted: tuple[EmotionSVR, Model, np.ndarray]) -> None:
    """Extreme inputs still give magnitudes in [0, 1]."""
    _, model, x = fitted
    out = model.predict_features(x * 1e3)
    assert out.shape == (len(x), 5)
    assert (out >= 0).all()
    assert (out <= 1).all()


def test_round_trip(fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path) -> None:
    """save then load gives the same id, metadata and predictions."""
    _, model, x = fitted
    npz, js = model.save(tmp_path / "m")
    assert npz.name == "m.npz"
    assert js.name == "m.json"
    loaded = load_model(tmp_path / "m.npz")
    assert loaded.id == model.id
    assert loaded.feature_names == PAPER_FEATURES
    assert loaded.emotions == EMOTIONS
    np.testing.assert_array_equal(loaded.predict_features(x), model.predict_features(x))
    with np.load(npz, allow_pickle=False) as z:
        assert all(z[k].dtype == np.float64 for k in z.files)


def _saved(model: Model, tmp_path: Path) -> tuple[Path, Path]:
    return model.save(tmp_path / "m")


def test_truncated_arrays_fail_naming_the_file(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A truncated .npz is a ModelFileError naming it."""
    npz, _ = _saved(fitted[1], tmp_path)
    npz.write_bytes(npz.read_bytes()[:200])
    with pytest.raises(ModelFileError, match=r"m\.npz: corrupt or truncated"):
        load_model(npz)


def test_flipped_bytes_fail_the_checksum(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """Arrays from another model (or silently corrupted) fail the metadata checksum."""
    npz, _ = _saved(fitted[1], tmp_path)
    other = EmotionSVR(C=1.0, gamma=0.01).fit(*_data(seed=5))
    Model.from_estimator(other, feature_set="paper33", feature_names=PAPER_FEATURES).save(
        tmp_path / "other"
    )
    npz.write_bytes((tmp_path / "other.npz").read_bytes())
    with pytest.raises(ModelFileError, match="checksum"):
        load_model(npz)


def test_foreign_and_garbage_metadata_fail(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """Metadata that is not JSON, or JSON of another format, is refused by name."""
    _, js = _saved(fitted[1], tmp_path)
    js.write_text("{not json", encoding="utf-8")
    with pytest.raises(ModelFileError, match=r"m\.json: not a model metadata file"):
        load_model(js)
    js.write_text(json.dumps({"format": "keras", "layers": []}), encoding="utf-8")
    with pytest.raises(ModelFileError, match="not an emomorph-svr model"):
        load_model(js)


def test_other_format_version_fails(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A model of another format version says which version it has and which is read."""
    _, js = _saved(fitted[1], tmp_path)
    meta = json.loads(js.read_text(encoding="utf-8"))
    meta["format_version"] = FORMAT_VERSION + 1
    js.write_text(json.dumps(meta), encoding="utf-8")
    with pytest.raises(ModelFileError, match=f"version {FORMAT_VERSION + 1}"):
        load_model(js)


def test_missing_file_and_pickled_npz_fail(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A missing file, or an .npz holding an object array, is refused (no pickle)."""
    with pytest.raises(ModelFileError, match="nothing"):
        load_model(tmp_path / "nothing")
    npz, _ = _saved(fitted[1], tmp_path)
    np.savez(npz, scaler_mean=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ModelFileError, match=r"m\.npz"):
        load_model(npz)


def test_shipped_model_loads_with_its_notice() -> None:
    """The default model loads without pickle, carries the license notice of both corpora,
    its nested-CV figures per corpus, a calibration and a confidence."""
    model = load_default_model()
    assert model.feature_names == EXTENDED_FEATURES
    assert "CC BY-NC-SA 4.0" in model.meta["license"]
    assert "Livingstone" in model.meta["attribution"]
    assert "nEMO" in model.meta["attribution"]
    assert model.meta["format_version"] == FORMAT_VERSION
    for corpus in ("ravdess", "nemo"):
        assert model.meta["cv_metrics"][corpus]["adapted_calibrated"]["mean_r"] > 0.5
    assert model.output_adaptation
    assert model.meta["calibrated"]
    assert model.has_confidence
    assert model.meta["hyperparameters"]["feature_weighting"] == "relevance"
    copies = augmentations_from_meta(model.meta)
    assert copies in ((), DEFAULT_AUGMENTATIONS)
    assert load_default_model() is model


def test_predict_rows_adapts_outputs_per_speaker() -> None:
    """A model with output_prior re-centres each speaker's magnitudes on the training mean by
    their running output mean; without an adapter the outputs are the model's own."""
    from predictor.adapt import SpeakerAdapter
    from predictor.api import predict_rows

    x, y = _data()
    est = EmotionSVR(C=2.0, gamma=0.02, epsilon=0.05).fit(x, y)
    prior_mean, prior_var = x.mean(axis=0), x.var(axis=0)
    kwargs = {"feature_set": "paper33", "feature_names": PAPER_FEATURES}
    model = Model.from_estimator(
        est,
        prior_mean=prior_mean,
        prior_var=prior_var,
        speaker_normalised=True,
        warmup=10,
        output_prior=y.mean(axis=0),
        **kwargs,
    )
    assert model.output_adaptation
    rows = _data(30, seed=4)[0] + 20.0  # a speaker whose features sit off the population
    ad = SpeakerAdapter(PAPER_FEATURES, warmup=10)
    got = np.vstack([predict_rows(r[None, :], model, speaker="s", adapter=ad) for r in rows])
    ref = SpeakerAdapter(PAPER_FEATURES, warmup=10)
    raw = []
    for r in rows:
        ref.update("s", r[None, :])
        raw.append(model.predict_features(ref.normalise("s", r[None, :], prior_mean, prior_var)))
    raw_rows = np.vstack(raw)
    running = np.cumsum(raw_rows, axis=0)
    n = np.arange(1, len(rows) + 1)[:, None]
    shrunk = (running + 10 * y.mean(axis=0)) / (n + 10)
    np.testing.assert_allclose(got, np.clip(raw_rows - shrunk + y.mean(axis=0), 0, 1), atol=1e-12)
    assert ad.outputs["s"].count == len(rows)
    plain = predict_rows(rows, model)
    z = (rows - prior_mean) / np.sqrt(prior_var)
    np.testing.assert_array_equal(plain, model.predict_features(z))
    with pytest.raises(ValueError, match="speaker-normalised"):
        Model.from_estimator(est, output_prior=y.mean(axis=0), **kwargs)


def test_version_2_files_load_uncalibrated_without_confidence(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A version 2 pair (no calibration, no confidence arrays) loads with the identity
    calibration and gives no confidence."""
    from predictor.api import predict_rows_with_confidence
    from predictor.model import ARRAYS_V2

    _, model, x = fitted
    meta = dict(model.meta, format_version=2)
    meta["arrays_sha256"] = _sha256(model.arrays, 2)
    np.savez(tmp_path / "v2.npz", **{k: model.arrays[k] for k in ARRAYS_V2})
    (tmp_path / "v2.json").write_text(json.dumps(meta), encoding="utf-8")
    old = load_model(tmp_path / "v2")
    assert not old.has_confidence
    mags, conf = predict_rows_with_confidence(x, old)
    assert conf is None
    np.testing.assert_array_equal(mags, model.predict_features(x))


def test_calibration_and_confidence_tables_apply_in_predict(
    fitted: tuple[EmotionSVR, Model, np.ndarray], tmp_path: Path
) -> None:
    """A version 3 model maps its outputs through its calibration table and gives each row
    the confidence its table reads at the row's kernel density; both survive a round trip."""
    from predictor.api import predict_rows_with_confidence
    from predictor.calibration import CALIBRATION_POINTS, CONFIDENCE_POINTS, density_score

    est, _, x = fitted
    halved = np.tile(np.linspace(0.0, 0.5, CALIBRATION_POINTS), (5, 1))
    scores = np.linspace(-50.0, 0.0, CONFIDENCE_POINTS)
    conf_table = np.vstack([scores, np.linspace(0.1, 0.9, CONFIDENCE_POINTS)])
    model = Model.from_estimator(
        est,
        feature_set="paper33",
        feature_names=PAPER_FEATURES,
        calibration=halved,
        confidence=conf_table,
    )
    model.save(tmp_path / "v3")
    again = load_model(tmp_path / "v3")
    mags, conf = predict_rows_with_confidence(x, again)
    raw, density = again.predict_with_density(again.standardise(x))
    np.testing.assert_allclose(mags, raw / 2, atol=1e-12)
    assert conf is not None
    expected = np.interp(density_score(density), scores, conf_table[1])
    np.testing.assert_allclose(conf, expected, atol=1e-12)
    bad = dict(again.arrays, calibration=halved[:, ::-1].copy())
    with pytest.raises(ModelFileError, match="increasing"):
        Model(bad, again.meta)._check("x")


def test_zero_sample_weight_rows_do_not_count() -> None:
    """Rows of weight 0 take no part in the fit (scaler, relevance weights, SVRs): the model
    predicts as one fitted without them."""
    x, y = _data()
    noise = np.random.default_rng(9).normal(0, 3, x[:40].shape)
    x_all, y_all = np.vstack([x, noise]), np.vstack([y, np.ones((40, 5))])
    w = np.r_[np.ones(len(x)), np.zeros(40)]
    weighted = EmotionSVR(C=2.0, gamma=0.02, feature_weighting="relevance").fit(x_all, y_all, w)
    alone = EmotionSVR(C=2.0, gamma=0.02, feature_weighting="relevance").fit(x, y)
    np.testing.assert_allclose(weighted.predict(x), alone.predict(x), atol=1e-3)
    with pytest.raises(ValueError, match="sample_weight"):
        EmotionSVR().fit(x, y, -np.ones(len(x)))
