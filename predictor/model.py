"""The emotion model: standardised features, one RBF support-vector regression per emotion.

:class:`predictor.estimator.EmotionSVR` is the scikit-learn estimator used for training and
search (it passes ``sklearn.utils.estimator_checks.parametrize_with_checks``). :class:`Model` is
what ships and runs, numpy only (scikit-learn is not imported to predict): the same function in
plain arrays, saved without pickle as ``NAME.npz`` (arrays) plus ``NAME.json`` (metadata), and
loaded with ``np.load(allow_pickle=False)``.

Inference shares one kernel computation across the five emotions: the support vectors of all five
SVRs are stored once as their union ``V`` (rows of the standardised feature space), their dual
coefficients as a matrix ``D`` (``len(V)`` x 5, zero where a vector does not support an emotion),
so ``y = clip(exp(-gamma * ||x - V||^2) @ D + b, 0, 1)`` for all five in one product.

Model file (format ``emomorph-svr``, :data:`FORMAT_VERSION`):

==================  ==============================================================================
``.npz`` array      meaning
==================  ==============================================================================
``scaler_mean``     (n_features,) StandardScaler mean
``scaler_scale``    (n_features,) StandardScaler scale
``support_vectors`` (n_sv, n_features) union of the support vectors, standardised
``dual_coef``       (n_sv, n_emotions) dual coefficients per emotion
``intercept``       (n_emotions,)
``prior_mean``      (n_features,) population mean for speaker adaptation (raw feature units)
``prior_var``       (n_features,) population within-speaker variance for speaker adaptation
``output_prior``    (n_emotions,) mean training magnitudes, the centre of output adaptation
                    (version 2; a version 1 file has none and loads with zeros and
                    ``output_adaptation`` false)
``calibration``     (n_emotions, 101) calibrated magnitude at predictions 0, 0.01, ..., 1
                    (:mod:`predictor.calibration`; version 3; older files load with the identity)
``confidence``      (2, 51) scores (row 0) and confidence at each (row 1) of the sentence
                    confidence (version 3; older files have no confidence, ``has_confidence``
                    false)
==================  ==============================================================================

The JSON holds ``format``, ``format_version``, ``feature_set``, ``feature_names``, ``emotions``,
``gamma``, ``hyperparameters``, ``speaker_normalised``, ``warmup``, ``output_adaptation``
(version 2), ``arrays_sha256`` (over the array bytes, so a corrupt file is caught), ``training``,
``cv_metrics``, ``versions``, ``license`` and ``attribution``.

A relevance-weighted estimator (``feature_weighting="relevance"``) exports its weights folded into
``scaler_scale`` (``scale / w``): the standardised-and-weighted rows are what the support vectors
live in, so inference is unchanged. Version 1 files (no ``output_prior``) and version 2 files (no
calibration, no confidence) still load.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import zipfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from predictor.calibration import (
    CALIBRATION_POINTS,
    CONFIDENCE_KERNEL_POWER,
    CONFIDENCE_POINTS,
)
from predictor.errors import ModelFileError
from schemas import EMOTIONS

FloatArray = npt.NDArray[np.float64]

FORMAT = "emomorph-svr"
FORMAT_VERSION = 3
#: Format versions this emomorph reads.
READABLE_VERSIONS = (1, 2, 3)
ARRAYS_V1 = (
    "scaler_mean",
    "scaler_scale",
    "support_vectors",
    "dual_coef",
    "intercept",
    "prior_mean",
    "prior_var",
)
ARRAYS_V2 = (*ARRAYS_V1, "output_prior")
ARRAYS = (*ARRAYS_V2, "calibration", "confidence")
#: Largest model file accepted, bytes (a security limit: the file is read into memory).
MAX_MODEL_BYTES = 256 << 20


def _array_names(version: int) -> tuple[str, ...]:
    return ARRAYS_V1 if version == 1 else ARRAYS_V2 if version == 2 else ARRAYS


def _no_confidence() -> FloatArray:
    return np.vstack([np.linspace(0.0, 1.0, CONFIDENCE_POINTS), np.zeros(CONFIDENCE_POINTS)])


def _sha256(arrays: dict[str, FloatArray], version: int = FORMAT_VERSION) -> str:
    h = hashlib.sha256()
    for name in _array_names(version):
        a = np.ascontiguousarray(arrays[name], dtype="<f8")
        h.update(name.encode())
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


@dataclass(frozen=True)
class Model:
    """A trained model in plain arrays; see the module docstring for the file format.

    Attributes:
        arrays: the arrays of :data:`ARRAYS`.
        meta: the JSON metadata.
    """

    arrays: dict[str, FloatArray]
    meta: dict[str, Any] = field(hash=False)
    _sv_norms: FloatArray = field(init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        # ||v||^2 of every support vector, computed once: the per-call kernel needs only z @ V.T.
        v = self.arrays["support_vectors"]
        norms = np.sum(v * v, axis=1) if v.ndim == 2 else np.zeros(0)
        object.__setattr__(self, "_sv_norms", norms)

    @property
    def id(self) -> str:
        """Short identity for messages' ``model`` field: format, feature set, content hash."""
        return f"{FORMAT}-{self.feature_set}-{self.meta['arrays_sha256'][:12]}"

    @property
    def feature_set(self) -> str:
        """Name of the feature set the model reads."""
        return str(self.meta["feature_set"])

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Feature order of the model's input."""
        return tuple(self.meta["feature_names"])

    @property
    def emotions(self) -> tuple[str, ...]:
        """Output order."""
        return tuple(self.meta["emotions"])

    @property
    def speaker_normalised(self) -> bool:
        """Trained on per-speaker z-scores (see :mod:`predictor.adapt`)."""
        return bool(self.meta["speaker_normalised"])

    @property
    def output_adaptation(self) -> bool:
        """Outputs are re-centred per speaker online (see :meth:`SpeakerAdapter.adapt_outputs`)."""
        return bool(self.meta.get("output_adaptation", False))

    @property
    def warmup(self) -> float:
        """Warm-up pseudo-count the model was trained with."""
        return float(self.meta.get("warmup", 0.0))

    @classmethod
    def from_estimator(
        cls,
        est: Any,
        *,
        feature_set: str,
        feature_names: Sequence[str],
        prior_mean: FloatArray | None = None,
        prior_var: FloatArray | None = None,
        speaker_normalised: bool = False,
        warmup: float = 0.0,
        output_prior: FloatArray | None = None,
        calibration: FloatArray | None = None,
        confidence: FloatArray | None = None,
        extra_meta: dict[str, Any] | None = None,
    ) -> Model:
        """Export a fitted :class:`predictor.estimator.EmotionSVR` with five outputs.

        With ``output_prior`` (mean training magnitudes) the model adapts its outputs per speaker
        (``output_adaptation``); it needs ``speaker_normalised``. ``calibration`` and
        ``confidence`` are the tables of :mod:`predictor.calibration` (default: the identity
        calibration and no confidence).
        """
        from predictor.calibration import identity_calibration

        if output_prior is not None and not speaker_normalised:
            raise ValueError("output adaptation needs a speaker-normalised model")
        if est.n_outputs_ != len(EMOTIONS):
            raise ValueError(f"the estimator has {est.n_outputs_} outputs, not {len(EMOTIONS)}")
        if not est.clip:
            raise ValueError("a shipped model clips its outputs to [0, 1]")
        union = sorted({int(i) for s in est.svrs_ for i in s.support_})
        pos = {i: j for j, i in enumerate(union)}
        n_feat = est.n_features_in_
        vectors = np.zeros((len(union), n_feat))
        dual = np.zeros((len(union), len(EMOTIONS)))
        for k, s in enumerate(est.svrs_):
            for row, idx, coef in zip(s.support_vectors_, s.support_, s.dual_coef_[0], strict=True):
                vectors[pos[int(idx)]] = row
                dual[pos[int(idx)], k] = coef
        weights = np.asarray(getattr(est, "feature_weights_", np.ones(n_feat)), np.float64)
        arrays = {
            "scaler_mean": np.asarray(est.scaler_.mean_, np.float64),
            "scaler_scale": np.asarray(est.scaler_.scale_, np.float64) / weights,
            "support_vectors": vectors,
            "dual_coef": dual,
            "intercept": np.array([float(s.intercept_[0]) for s in est.svrs_]),
            "prior_mean": np.zeros(n_feat) if prior_mean is None else np.asarray(prior_mean),
            "prior_var": np.ones(n_feat) if prior_var is None else np.asarray(prior_var),
            "output_prior": np.zeros(len(EMOTIONS))
            if output_prior is None
            else np.asarray(output_prior, np.float64),
            "calibration": identity_calibration(len(EMOTIONS))
            if calibration is None
            else np.asarray(calibration, np.float64),
            "confidence": _no_confidence()
            if confidence is None
            else np.asarray(confidence, np.float64),
        }
        meta = {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "feature_set": feature_set,
            "feature_names": list(feature_names),
            "emotions": list(EMOTIONS),
            "gamma": est.gamma_,
            "hyperparameters": {
                "C": est.C,
                "gamma": est.gamma,
                "epsilon": est.epsilon,
                "feature_weighting": getattr(est, "feature_weighting", "none"),
            },
            "speaker_normalised": speaker_normalised,
            "warmup": warmup,
            "output_adaptation": output_prior is not None,
            "calibrated": calibration is not None,
            "has_confidence": confidence is not None,
            "confidence_kernel_power": CONFIDENCE_KERNEL_POWER,
            "arrays_sha256": _sha256(arrays),
            "versions": _versions(),
            **(extra_meta or {}),
        }
        model = cls(arrays, meta)
        model._check("<new model>")
        return model

    def _check(self, name: str) -> None:
        a, n_feat = self.arrays, len(self.feature_names)
        n_sv = a["support_vectors"].shape[0] if a["support_vectors"].ndim == 2 else -1
        shapes = {
            "scaler_mean": (n_feat,),
            "scaler_scale": (n_feat,),
            "support_vectors": (n_sv, n_feat),
            "dual_coef": (n_sv, len(self.emotions)),
            "intercept": (len(self.emotions),),
            "prior_mean": (n_feat,),
            "prior_var": (n_feat,),
            "output_prior": (len(self.emotions),),
            "calibration": (len(self.emotions), CALIBRATION_POINTS),
            "confidence": (2, CONFIDENCE_POINTS),
        }
        for key, shape in shapes.items():
            if a[key].shape != shape:
                raise ModelFileError(
                    name, f"array {key} has shape {a[key].shape}, expected {shape}"
                )
            if not np.isfinite(a[key]).all():
                raise ModelFileError(name, f"array {key} holds NaN or infinite values")
        if (a["scaler_scale"] <= 0).any() or (a["prior_var"] < 0).any():
            raise ModelFileError(name, "scales must be positive")
        if (np.diff(a["calibration"], axis=1) < 0).any() or (
            np.diff(a["confidence"][0]) <= 0
        ).any():
            raise ModelFileError(name, "calibration and confidence tables must be increasing")
        gamma = self.meta.get("gamma")
        if not isinstance(gamma, int | float) or not math.isfinite(gamma) or gamma <= 0:
            raise ModelFileError(name, "gamma must be a positive number")
        if tuple(self.emotions) != EMOTIONS:
            raise ModelFileError(name, f"emotions {self.emotions} are not {EMOTIONS}")

    @property
    def has_confidence(self) -> bool:
        """Whether the model gives a per-sentence confidence (a fitted ``confidence`` table)."""
        return bool(self.meta.get("has_confidence", False))

    def standardise(self, features: FloatArray) -> FloatArray:
        """The scaler's transform of ``(n, n_features)`` rows."""
        return (features - self.arrays["scaler_mean"]) / self.arrays["scaler_scale"]

    def predict_standardised(self, z: FloatArray) -> FloatArray:
        """Magnitudes ``(n, 5)`` in [0, 1] of already standardised rows; one kernel for all."""
        return self.predict_with_density(z)[0]

    def predict_with_density(self, z: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Magnitudes ``(n, 5)`` of standardised rows (uncalibrated) and each row's mean value of
        the confidence's kernel (the model's to the power ``confidence_kernel_power`` of the
        metadata, default 1) against the support vectors."""
        v = self.arrays["support_vectors"]
        d2 = np.sum(z * z, axis=1)[:, None] + self._sv_norms[None, :] - 2.0 * (z @ v.T)
        kernel = np.exp(-float(self.meta["gamma"]) * np.maximum(d2, 0.0))
        out = kernel @ self.arrays["dual_coef"] + self.arrays["intercept"]
        power = float(self.meta.get("confidence_kernel_power", 1.0))
        narrow = kernel if power == 1.0 else np.power(kernel, power)
        density = narrow.mean(axis=1) if kernel.shape[1] else np.zeros(len(z))
        return np.asarray(np.clip(out, 0.0, 1.0), np.float64), np.asarray(density, np.float64)

    def calibrate(self, magnitudes: FloatArray) -> FloatArray:
        """The calibration table applied to (adapted) magnitudes ``(n, 5)``."""
        from predictor.calibration import calibrate

        return calibrate(magnitudes, self.arrays["calibration"])

    def confidence(self, density: FloatArray) -> FloatArray | None:
        """Per-row confidence 0..1 from :meth:`predict_with_density`'s density (``None`` for a
        model without a confidence table)."""
        if not self.has_confidence:
            return None
        from predictor.calibration import confidence, density_score

        return confidence(density_score(density), self.arrays["confidence"])

    def predict_features(self, features: FloatArray) -> FloatArray:
        """Magnitudes ``(n, 5)`` in [0, 1] of model-input rows ``(n, n_features)``."""
        x = np.asarray(features, np.float64).reshape(-1, len(self.feature_names))
        return self.predict_standardised(self.standardise(x))

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``PATH.npz`` and ``PATH.json`` (a ``.npz``/``.json`` suffix is replaced)."""
        npz, js = model_paths(path)
        npz.parent.mkdir(parents=True, exist_ok=True)
        with npz.open("wb") as f:
            arrays: dict[str, Any] = {
                k: np.ascontiguousarray(self.arrays[k], "<f8")
                for k in _array_names(int(self.meta["format_version"]))
            }
            np.savez(f, **arrays)
        js.write_text(json.dumps(self.meta, indent=1, sort_keys=True) + "\n", encoding="utf-8")
        return npz, js


def _versions() -> dict[str, str]:
    import sklearn

    from predictor import __version__

    return {"emomorph": __version__, "numpy": np.__version__, "scikit-learn": sklearn.__version__}


def model_paths(path: str | Path) -> tuple[Path, Path]:
    """The ``.npz`` and ``.json`` paths of a model named by either file or the common stem."""
    p = Path(path)
    stem = p.with_suffix("") if p.suffix in (".npz", ".json") else p
    return stem.with_name(stem.name + ".npz"), stem.with_name(stem.name + ".json")


def load_model(path: str | Path) -> Model:
    """Load a model file pair without pickle.

    Raises:
        ModelFileError: missing, unreadable, corrupt, truncated, foreign or of another format
            version; the message names the file.
    """
    npz, js = model_paths(path)
    for p in (npz, js):
        try:
            size = p.stat().st_size
        except OSError as exc:
            raise ModelFileError(str(p), f"cannot read the model file ({exc.strerror})") from None
        if size > MAX_MODEL_BYTES:
            raise ModelFileError(str(p), f"{size} bytes, over the {MAX_MODEL_BYTES} byte limit")
    try:
        meta = json.loads(js.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(str(js), f"not a model metadata file ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ModelFileError(
            str(js),
            f"not an {FORMAT} model (format field is "
            f"{meta.get('format') if isinstance(meta, dict) else None!r})",
        )
    version = meta.get("format_version")
    if version not in READABLE_VERSIONS or isinstance(version, bool):
        raise ModelFileError(
            str(js),
            f"model format version {version!r}; this emomorph reads versions "
            f"{', '.join(str(v) for v in READABLE_VERSIONS)}",
        )
    if version == 1 and meta.get("output_adaptation"):
        raise ModelFileError(str(js), "a version 1 model cannot adapt outputs")
    for key in (
        "feature_set",
        "feature_names",
        "emotions",
        "gamma",
        "arrays_sha256",
        "speaker_normalised",
    ):
        if key not in meta:
            raise ModelFileError(str(js), f"metadata lacks {key!r}")
    if not isinstance(meta["feature_names"], list) or not all(
        isinstance(n, str) for n in meta["feature_names"]
    ):
        raise ModelFileError(str(js), "feature_names must be a list of strings")
    if not isinstance(meta["emotions"], list) or not all(
        isinstance(n, str) for n in meta["emotions"]
    ):
        raise ModelFileError(str(js), "emotions must be a list of strings")
    try:
        # Read the bytes first: np.load on a path leaks the handle when the zip is damaged.
        with np.load(io.BytesIO(npz.read_bytes()), allow_pickle=False) as z:
            names = _array_names(version)
            missing = [k for k in names if k not in z.files]
            if missing:
                raise ModelFileError(str(npz), f"arrays missing: {', '.join(missing)}")  # noqa: TRY301
            arrays = {k: np.asarray(z[k], dtype=np.float64) for k in names}
    except ModelFileError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise ModelFileError(str(npz), f"corrupt or truncated model arrays ({exc})") from None
    if _sha256(arrays, version) != meta["arrays_sha256"]:
        raise ModelFileError(
            str(npz),
            "arrays do not match the checksum in the metadata (corrupt, or from another model)",
        )
    if version == 1:  # no output adaptation: a neutral centre keeps the arrays uniform
        arrays["output_prior"] = np.zeros(len(meta["emotions"]))
    if version in (1, 2):  # no calibration, no confidence
        from predictor.calibration import identity_calibration

        arrays["calibration"] = identity_calibration(len(meta["emotions"]))
        arrays["confidence"] = _no_confidence()
        meta = {**meta, "calibrated": False, "has_confidence": False}
    model = Model(arrays, meta)
    model._check(str(npz))
    return model
