"""Property-based fuzzing of every decoder the network or a user feeds.

Each test states the one outcome allowed for hostile input: a value, or the package's own error
(``InputRejected``, ``SchemaError``, ``ConfigError``, ``GltfError``, ``ModelFileError``,
``ProfileError``, ``PredictorError``); any other exception is a crash and a slow example is a
hang (hypothesis' deadline). ``EMOMORPH_FUZZ_EXAMPLES`` sets the examples per test (default 150
for ``make test``); docs/RELIABILITY.md gives the counts of a long run.

Decoders covered: MQTT payloads on every input topic through :class:`InputRouter` (whole WAV,
start/pcm/end streams, playback, Hermes ``playBytes``, analyses from other bridges, unknown
topics), WebSocket client messages (and the retargeting they drive), TOML config files and
``EMOMORPH_*`` variables, glTF/GLB files, model files, rig profile files and WAV decoding in the
predictor.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import struct
import tempfile
import warnings
import zipfile
from datetime import timedelta
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent_bridge.config import (
    BridgeConfig,
    ConfigDeprecationWarning,
    Key,
    load_config,
    setting_keys,
)
from agent_bridge.errors import ConfigError, InputRejected
from agent_bridge.inputs.mqtt import (
    AnalysisArrived,
    AnalyzeSamples,
    AnalyzeWav,
    Duplicate,
    InputRouter,
    PlaybackAt,
    StreamGrew,
)
from agent_bridge.inputs.streams import StreamAssembler
from agent_bridge.shell.demo import load_clips
from schemas import (
    ERROR_CODES,
    MAX_ID_BYTES,
    ErrorEvent,
    SchemaError,
    Topics,
    decode_client_message,
    validate_id,
)

EXAMPLES = int(os.environ.get("EMOMORPH_FUZZ_EXAMPLES", "150"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=timedelta(seconds=5),  # an input that takes this long is a hang
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    database=None,
)
MAX_WAV = 200_000  # a small limit, so the over-limit branch is reached too


# --- strategies ---------------------------------------------------------------------------------
ids = st.one_of(
    st.sampled_from(["robot", "u1", "agent-7", "utt_0.2"]),
    st.text(min_size=0, max_size=MAX_ID_BYTES + 20),
    st.text(alphabet="ab/+#$\x00 .", max_size=6),
)


def riff(
    fmt: int, channels: int, rate: int, bits: int, body: bytes, data_size: int | None
) -> bytes:
    """A RIFF/WAVE file with the given header fields (consistent or not)."""
    block = max(1, channels * max(bits, 8) // 8)
    size = len(body) if data_size is None else data_size
    header = struct.pack(
        "<4sI4s4sIHHIIHH4sI",
        b"RIFF",
        (36 + size) & 0xFFFFFFFF,
        b"WAVE",
        b"fmt ",
        16,
        fmt & 0xFFFF,
        channels & 0xFFFF,
        rate & 0xFFFFFFFF,
        (rate * block) & 0xFFFFFFFF,
        block & 0xFFFF,
        bits & 0xFFFF,
        b"data",
        size & 0xFFFFFFFF,
    )
    return header + body


wav_like = st.builds(
    riff,
    st.sampled_from([1, 3, 2, 0xFFFE, 0]),
    st.integers(0, 3),
    st.sampled_from([8000, 16000, 22050, 44100, 48000, 96000, 0, 1, 2**31]),
    st.sampled_from([16, 24, 32, 8, 0, 13]),
    st.binary(max_size=4000),
    st.one_of(st.none(), st.integers(0, 2**32 - 1)),
)
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=30),
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=12), inner, max_size=6)
    ),
    max_leaves=20,
)
known_keys = st.sampled_from(
    [
        "type",
        "version",
        "sample_rate",
        "channels",
        "format",
        "sentences",
        "chunks",
        "started_at",
        "agent",
        "utterance",
        "duration",
        "envelope",
        "magnitudes",
        "targets",
        "text",
    ]
)
json_objects = st.dictionaries(known_keys, json_values, max_size=8)


def _dump(value: Any) -> bytes:
    return json.dumps(value, allow_nan=True).encode()


payloads = st.one_of(
    st.binary(max_size=3000),
    json_values.map(_dump),
    json_objects.map(_dump),
    wav_like,
    st.integers(MAX_WAV - 10, MAX_WAV + 10).map(lambda n: riff(1, 1, 16000, 16, b"\0" * n, None)),
)


@st.composite
def input_topics(draw: st.DrawFn) -> str:
    """Topics the bridge subscribes to, with hostile ids, plus foreign and malformed ones."""
    agent, utterance = draw(ids), draw(ids)
    shape = draw(
        st.sampled_from(
            ["wav", "start", "end", "playback", "pcm", "hermes", "analysis", "foreign", "raw"]
        )
    )
    if shape == "pcm":
        seq = draw(st.one_of(st.integers(-5, 2_000_000).map(str), st.text(max_size=5)))
        return f"eca/{agent}/utterance/{utterance}/pcm/{seq}"
    if shape == "hermes":
        return f"hermes/audioServer/{agent}/playBytes/{utterance}"
    if shape == "analysis":
        return f"eca/{agent}/analysis"
    if shape == "foreign":
        return draw(st.sampled_from(["eca", "ecax", "other", "hermes/audioServer"])) + "/" + agent
    if shape == "raw":
        return draw(st.text(max_size=300))
    return f"eca/{agent}/utterance/{utterance}/{shape}"


# --- MQTT input routing ---------------------------------------------------------------------------
def _check_rejection(router: InputRouter, exc: InputRejected) -> None:
    assert exc.code in ERROR_CODES
    event = ErrorEvent.decode(exc.event().encode())
    assert event.code == exc.code
    topic = router.topics.error_for(exc.agent, "bridge-1")
    levels = topic.split("/")
    assert "+" not in topic and "#" not in topic and "\x00" not in topic, topic
    assert all(levels), topic
    assert len(topic.encode()) < 1024


def _check_action(action: object) -> None:
    assert isinstance(
        action, AnalyzeWav | AnalyzeSamples | PlaybackAt | AnalysisArrived | Duplicate | StreamGrew
    )
    if isinstance(action, AnalysisArrived):
        validate_id(action.analysis.agent)
        return
    # Ids reach topic builders and the audio cache only after validation.
    validate_id(action.agent)
    validate_id(action.utterance)
    if isinstance(action, AnalyzeWav):
        assert len(action.wav) <= MAX_WAV
        assert action.duration > 0
    if isinstance(action, PlaybackAt):
        assert math.isfinite(action.started_at)


def _new_router() -> InputRouter:
    assembler = StreamAssembler(max_bytes=MAX_WAV, max_per_agent=3, max_total=6)
    return InputRouter(Topics("eca"), assembler, max_wav_bytes=MAX_WAV)


@FUZZ
@given(topic=input_topics(), payload=payloads)
def test_router_single_message(topic: str, payload: bytes) -> None:
    """Any payload on any topic: an action with validated ids, nothing, or one rejection
    whose event encodes and whose error topic is a plain topic."""
    router = _new_router()
    try:
        action = router.route(topic, payload, 0.0)
    except InputRejected as exc:
        _check_rejection(router, exc)
        return
    if action is not None:
        _check_action(action)


stream_steps = st.lists(
    st.tuples(
        st.sampled_from(["start", "pcm", "end", "wav", "playback"]),
        st.sampled_from(["robot", "other"]),
        st.sampled_from(["s1", "s2", "s3", "s4"]),
        st.integers(-1, 6),
        st.one_of(
            st.sampled_from(
                [
                    b'{"sample_rate": 16000, "channels": 1}',
                    b'{"sample_rate": 16000, "channels": 2, "format": "s16le"}',
                    b'{"chunks": 2}',
                    b'{"chunks": 0}',
                    b'{"started_at": 1.5}',
                ]
            ),
            st.binary(max_size=700),
            json_objects.map(_dump),
        ),
    ),
    max_size=40,
)


@FUZZ
@given(steps=stream_steps)
def test_router_message_sequences(steps: list[tuple[str, str, str, int, bytes]]) -> None:
    """Streams in any order (missing, repeated, out-of-order chunks; ends without starts):
    every message is handled, and the open streams stay within their limits."""
    router = _new_router()
    now = 0.0
    for kind, agent, utterance, seq, payload in steps:
        topic = f"eca/{agent}/utterance/{utterance}/" + (f"pcm/{seq}" if kind == "pcm" else kind)
        now += 0.1
        try:
            action = router.route(topic, payload, now)
        except InputRejected as exc:
            _check_rejection(router, exc)
            continue
        if action is not None:
            _check_action(action)
        assert len(router.assembler) <= 6
        assert router.assembler.open_for(agent) <= 3
    for exc in router.assembler.expire(now + 1000.0, 30.0):
        _check_rejection(router, exc)
    assert len(router.assembler) == 0


# --- WebSocket client messages --------------------------------------------------------------------
client_messages = st.one_of(
    st.text(max_size=2000),
    json_values.map(lambda v: json.dumps(v, allow_nan=True)),
    st.fixed_dictionaries(
        {"type": st.just("hello")},
        optional={
            "version": json_values,
            "targets": st.one_of(
                st.lists(st.text(max_size=80), max_size=300),
                st.lists(
                    st.sampled_from(
                        ["jawOpen", "mouthSmileLeft", "mouthSmile", "browInnerUp_L", "happy", "aa"]
                    ),
                    max_size=60,
                ),
                json_values,
            ),
        },
    ).map(json.dumps),
)


@FUZZ
@given(message=client_messages, profile=st.sampled_from(["emotion", "arkit", "vrm"]))
def test_client_messages_and_retargeting(message: str, profile: str) -> None:
    """A viewer's text message: a hello, or SchemaError (the server closes with 1008); a
    hello's names always retarget to a rig whose frames have one weight per target."""
    try:
        hello = decode_client_message(message)
    except SchemaError:
        return
    animation = pytest.importorskip("agent_bridge.animation")
    if not hasattr(animation, "retarget"):
        pytest.skip("animation engine not merged yet")
    result = animation.retarget(animation.load_profile(profile), list(hello.targets))
    assert set(result.rig.targets) <= set(hello.targets)
    assert set(result.unmatched) <= set(hello.targets)


# --- config files and environment -----------------------------------------------------------------
#: Every setting by section, plus some old flat names (still loaded, with a warning) and a typo.
SETTING_KEYS = setting_keys()
LEGACY_NAMES = ["broker_url", "fps", "http", "http_port", "render_size", "viewer_buffer_bytes"]
toml_scalars = st.one_of(
    st.booleans(),
    st.integers(-(2**63), 2**63 - 1),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=40),
    st.sampled_from(["mqtt://127.0.0.1:1883", "mqtts://h:99999", "5", "3.1.1", "all", "arkit"]),
)
toml_values = st.one_of(toml_scalars, st.lists(st.text(max_size=10), max_size=4))


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(value)  # a TOML basic string is JSON-compatible for these texts


def _toml_sections(values: dict[Key, Any]) -> str:
    by_section: dict[str, list[str]] = {}
    for key, value in values.items():
        by_section.setdefault(key.section, []).append(f"{key.name} = {_toml_value(value)}")
    return "\n".join(f"[{s}]\n" + "\n".join(lines) for s, lines in by_section.items())


toml_documents = st.one_of(
    st.dictionaries(st.sampled_from(SETTING_KEYS), toml_values, max_size=8).map(_toml_sections),
    st.dictionaries(
        st.sampled_from([*LEGACY_NAMES, "unknown_setting"]), toml_values, max_size=5
    ).map(lambda d: "\n".join(f"{k} = {_toml_value(v)}" for k, v in d.items())),
    st.dictionaries(st.sampled_from(["mqt", "outputs", "outputs.vmc", "bridge"]), toml_scalars).map(
        lambda d: "\n".join(f"[{k}]\nx = {_toml_value(v)}" for k, v in d.items())
    ),
    st.text(max_size=400),
)


def _load_quietly(**kwargs: Any) -> BridgeConfig:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConfigDeprecationWarning)
        return load_config({}, **kwargs)


@FUZZ
@given(document=toml_documents, raw=st.one_of(st.none(), st.binary(max_size=200)))
def test_config_files(document: str, raw: bytes | None) -> None:
    """A TOML file (or raw bytes) as ``--config``: a valid BridgeConfig or one ConfigError."""
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "bridge.toml"
        if raw is None:
            path.write_text(document, encoding="utf-8")
        else:
            path.write_bytes(raw)
        try:
            config = _load_quietly(config_file=path, environ={})
        except ConfigError as exc:
            assert str(exc)
            return
    assert isinstance(config, BridgeConfig)
    assert 1.0 <= config.animation.fps <= 120.0


@FUZZ
@given(
    env=st.dictionaries(
        st.sampled_from(
            [k.env for k in SETTING_KEYS]
            + [f"EMOMORPH_{k.upper()}" for k in LEGACY_NAMES]
            + ["EMOMORPH_BROKER", "EMOMORPH_MQTT_UNKNOWN", "EMOMORPH_DATA"]
        ),
        st.text(max_size=30),
        max_size=6,
    )
)
def test_config_environment(env: dict[str, str]) -> None:
    """Any ``EMOMORPH_*`` values: a valid BridgeConfig or one ConfigError naming a setting."""
    try:
        config = _load_quietly(environ=env)
    except ConfigError as exc:
        assert str(exc)
        return
    assert isinstance(config, BridgeConfig)


# --- glTF / GLB files -----------------------------------------------------------------------------
def _gltf() -> Any:
    gltf = pytest.importorskip("morph_gpu.gltf")
    if not hasattr(gltf, "read_glb_or_gltf"):
        pytest.skip("glTF reader not merged yet")
    return gltf


@st.composite
def glb_mutations(draw: st.DrawFn) -> bytes:
    """A valid GLB, cut, bit-flipped, its header rewritten, or its JSON chunk edited."""
    gltf = _gltf()
    data = bytearray(_default_face_glb(gltf))
    how = draw(st.sampled_from(["truncate", "flip", "json", "header"]))
    if how == "truncate":
        return bytes(data[: draw(st.integers(0, len(data)))])
    if how == "flip":
        for _ in range(draw(st.integers(1, 20))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= 1 << draw(st.integers(0, 7))
        return bytes(data)
    if how == "header":
        i = draw(st.integers(0, 19))
        data[i : i + 4] = struct.pack("<I", draw(st.integers(0, 2**32 - 1)))
        return bytes(data[: len(data)])
    (json_len,) = struct.unpack_from("<I", data, 12)
    doc = json.loads(bytes(data[20 : 20 + json_len]))
    path = draw(st.sampled_from(["accessors", "bufferViews", "meshes", "buffers", "asset"]))
    items = doc.get(path)
    if isinstance(items, list) and items:
        item = items[draw(st.integers(0, len(items) - 1))]
        if isinstance(item, dict) and item:
            key = draw(st.sampled_from(sorted(item)))
            item[key] = draw(json_values)
    else:
        doc[path] = draw(json_values)
    body = json.dumps(doc).encode()
    body += b" " * (-len(body) % 4)
    rest = bytes(data[20 + json_len :])
    return (
        struct.pack("<4sII", b"glTF", 2, 12 + 8 + len(body) + len(rest))
        + struct.pack("<I4s", len(body), b"JSON")
        + body
        + rest
    )


_SMALL_GLB: list[bytes] = []


def _default_face_glb(gltf: Any) -> bytes:
    """A small two-mesh morph model written by morph_gpu's own writer (the default face is
    8 MB and takes tens of seconds to build; the container and accessor code is the same)."""
    if not _SMALL_GLB:
        morph_gpu = pytest.importorskip("morph_gpu")
        rng = np.random.default_rng(7)

        def primitive(n: int, targets: int, colors: bool) -> Any:
            normals = rng.normal(size=(n, 3)).astype(np.float32)
            normals /= np.linalg.norm(normals, axis=1, keepdims=True)
            return morph_gpu.Primitive(
                positions=rng.normal(size=(n, 3)).astype(np.float32),
                normals=normals,
                indices=rng.integers(0, n, size=(n, 3)).astype(np.uint32),
                target_positions=rng.normal(size=(targets, n, 3)).astype(np.float32) * 0.01,
                target_normals=np.zeros((targets, n, 3), np.float32),
                colors=rng.uniform(size=(n, 3)).astype(np.float32) if colors else None,
            )

        model = morph_gpu.MorphModel(
            (
                morph_gpu.MorphMesh("face", ("happy", "jawOpen"), (primitive(12, 2, True),)),
                morph_gpu.MorphMesh("eyes", ("blink",), (primitive(6, 1, False),)),
            )
        )
        _SMALL_GLB.append(morph_gpu.to_glb(model))
    return _SMALL_GLB[0]


@FUZZ
@given(data=st.one_of(glb_mutations(), st.binary(max_size=2000)))
def test_gltf_files(data: bytes) -> None:
    """A damaged or random .glb: a model or one GltfError, never another exception."""
    gltf = _gltf()
    errors = pytest.importorskip("morph_gpu.errors")
    try:
        gltf.read_glb_or_gltf(data)
    except errors.GltfError:
        return


# --- model files ----------------------------------------------------------------------------------
def _model_module() -> Any:
    model = pytest.importorskip("predictor.model")
    if not hasattr(model, "load_model"):
        pytest.skip("predictor not merged yet")
    return model


@st.composite
def model_files(draw: st.DrawFn) -> tuple[bytes, bytes]:
    """The shipped model's .npz and .json, damaged in one of several ways."""
    model = _model_module()
    api = pytest.importorskip("predictor.api")
    npz_path, json_path = model.model_paths(api.default_model_path())
    npz, meta_text = npz_path.read_bytes(), json_path.read_text()
    meta = json.loads(meta_text)
    how = draw(st.sampled_from(["npz_cut", "npz_flip", "meta_field", "meta_text", "arrays"]))
    if how == "npz_cut":
        return npz[: draw(st.integers(0, len(npz)))], meta_text.encode()
    if how == "npz_flip":
        data = bytearray(npz)
        for _ in range(draw(st.integers(1, 10))):
            data[draw(st.integers(0, len(data) - 1))] ^= 0xFF
        return bytes(data), meta_text.encode()
    if how == "meta_field":
        key = draw(st.sampled_from(sorted(meta)))
        meta[key] = draw(json_values)
        return npz, json.dumps(meta, allow_nan=True).encode()
    if how == "meta_text":
        return npz, draw(st.binary(max_size=300))
    # Arrays of other shapes, dtypes or values, with a matching checksum so that the structural
    # checks behind it are reached.
    with np.load(io.BytesIO(npz), allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    name = draw(st.sampled_from(sorted(arrays)))
    shape = draw(st.lists(st.integers(0, 4), max_size=3))
    fill = draw(st.sampled_from([0.0, math.nan, math.inf, -1.0, 1e308]))
    arrays[name] = np.full(shape, fill)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    mod_arrays = {k: np.asarray(v, dtype=np.float64) for k, v in arrays.items()}
    with contextlib.suppress(KeyError, ValueError):
        meta["arrays_sha256"] = model._sha256(mod_arrays)
    return buf.getvalue(), json.dumps(meta, allow_nan=True).encode()


# Support vectors of 1e308 (with a matching checksum) overflow in Model.__post_init__'s norms
# before the model's checks run: a NumPy warning, reported to the predictor, not a crash.
@pytest.mark.filterwarnings("ignore:overflow encountered in multiply:RuntimeWarning")
@FUZZ
@given(files=model_files())
def test_model_files(files: tuple[bytes, bytes]) -> None:
    """A damaged model file pair: a Model or one ModelFileError; never unpickling."""
    model = _model_module()
    errors = pytest.importorskip("predictor.errors")
    npz, meta = files
    with tempfile.TemporaryDirectory() as folder:
        base = Path(folder) / "m"
        Path(f"{base}.npz").write_bytes(npz)
        Path(f"{base}.json").write_bytes(meta)
        try:
            model.load_model(base)
        except errors.ModelFileError:
            return


def test_model_npz_with_pickled_object_is_refused() -> None:
    """An .npz holding an object array (which only pickle can read) is refused as corrupt."""
    model = _model_module()
    errors = pytest.importorskip("predictor.errors")
    api = pytest.importorskip("predictor.api")
    npz_path, json_path = model.model_paths(api.default_model_path())
    with np.load(npz_path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    first = sorted(arrays)[0]
    arrays[first] = np.array([{"payload": 1}], dtype=object)
    with tempfile.TemporaryDirectory() as folder:
        base = Path(folder) / "m"
        with zipfile.ZipFile(f"{base}.npz", "w") as archive:
            for key, value in arrays.items():
                buf = io.BytesIO()
                np.save(buf, value, allow_pickle=True)
                archive.writestr(f"{key}.npy", buf.getvalue())
        Path(f"{base}.json").write_text(json_path.read_text())
        with pytest.raises(errors.ModelFileError):
            model.load_model(base)


# --- rig profile files ----------------------------------------------------------------------------
@FUZZ
@given(
    document=st.one_of(
        json_values.map(_dump),
        st.binary(max_size=500),
        st.fixed_dictionaries(
            {},
            optional={
                "name": json_values,
                "targets": json_values,
                "version": json_values,
                "gains": json_values,
                "mouth": json_values,
            },
        ).map(_dump),
    )
)
def test_profile_files(document: bytes) -> None:
    """A rig profile file of any content: a profile or one ProfileError."""
    animation = pytest.importorskip("agent_bridge.animation")
    if not hasattr(animation, "load_profile"):
        pytest.skip("animation engine not merged yet")
    errors = pytest.importorskip("agent_bridge.animation.errors")
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "profile.json"
        path.write_bytes(document)
        try:
            animation.load_profile(path)
        except errors.ProfileError:
            return


# --- WAV decoding in the predictor ----------------------------------------------------------------
@pytest.fixture(scope="module")
def predictor_audio() -> Any:
    """``predictor.audio``, warmed on a real clip: its first call imports the resampler, which
    must not count against the first fuzz example's deadline."""
    audio = pytest.importorskip("predictor.audio")
    if not hasattr(audio, "decode_audio"):
        pytest.skip("predictor not merged yet")
    audio.decode_audio(load_clips()[0].wav)
    return audio


# A float WAV holding signalling-NaN bit patterns makes numpy warn in the float32 -> float64
# cast (predictor.audio._decode_wav) before the finiteness check rejects it as BadAudioError;
# the warning is noise in the worker's stderr, reported to the predictor, not a crash.
@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")
@FUZZ
@given(data=st.one_of(wav_like, st.binary(max_size=3000)))
def test_predictor_decodes_hostile_wavs(predictor_audio: Any, data: bytes) -> None:
    """WAV bytes as the analysis worker gets them: audio or one PredictorError."""
    audio = predictor_audio
    errors = pytest.importorskip("predictor.errors")
    try:
        audio.decode_audio(data)
    except errors.PredictorError:
        return
