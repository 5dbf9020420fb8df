"""Coverage-guided fuzzing (atheris, libFuzzer) of the byte-level decoders; not run in CI.

Where coverage guidance pays: parsers of binary containers whose deep branches random bytes
rarely reach — the RIFF/WAVE header (``schemas.parse_wav_header``, fed by every MQTT ``wav``
payload), the whole MQTT input routing of a WAV (``InputRouter.route``), the predictor's audio
decoder and the GLB container (``morph_gpu.gltf.read_glb_or_gltf``). A target passes when every
input ends in a value or the package's own error; anything else stops libFuzzer with the input.

Usage (atheris is an optional tool: ``pip install atheris==3.0.0``)::

    python bench/fuzz_atheris.py wav -atheris_runs=200000
    python bench/fuzz_atheris.py router -max_total_time=120
    python bench/fuzz_atheris.py audio -max_total_time=120
    python bench/fuzz_atheris.py glb -max_total_time=120
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Callable

import atheris

with atheris.instrument_imports():
    from agent_bridge.errors import InputRejected
    from agent_bridge.inputs.mqtt import InputRouter
    from agent_bridge.inputs.streams import StreamAssembler
    from schemas import SchemaError, Topics, parse_wav_header

    try:
        from morph_gpu.errors import GltfError
        from morph_gpu.gltf import read_glb_or_gltf
        from predictor.audio import decode_audio
        from predictor.errors import PredictorError
    except ImportError:  # a checkout without the predictor or morph_gpu: only wav and router
        pass

# Seeds: a valid 16-bit mono header and a float stereo one, so mutations start near the format.
_SEEDS = (
    b"RIFF$\x00\x00\x00WAVEfmt \x10\x00\x00\x00\x01\x00\x01\x00\x80>\x00\x00\x00}\x00\x00"
    b"\x02\x00\x10\x00data\x00\x00\x00\x00",
    b"RIFF$\x00\x00\x00WAVEfmt \x10\x00\x00\x00\x03\x00\x02\x00D\xac\x00\x00 b\x05\x00"
    b"\x08\x00 \x00data\x00\x00\x00\x00",
)


def wav(data: bytes) -> None:
    with contextlib.suppress(SchemaError):
        parse_wav_header(data)


_ROUTER = InputRouter(
    Topics("eca"),
    StreamAssembler(max_bytes=1 << 20, max_per_agent=4, max_total=8),
    max_wav_bytes=1 << 20,
)


def router(data: bytes) -> None:
    fdp = atheris.FuzzedDataProvider(data)
    t = _ROUTER.topics
    topic = fdp.PickValueInList(
        [
            t.wav("a", "u"),
            t.start("a", "u"),
            t.end("a", "u"),
            t.playback("a", "u"),
            t.pcm("a", "u", 0),
            t.pcm("a", "u", 1),
        ]
    )
    with contextlib.suppress(InputRejected):
        _ROUTER.route(topic, fdp.ConsumeBytes(fdp.remaining_bytes()), 0.0)


def audio(data: bytes) -> None:
    with contextlib.suppress(PredictorError):
        decode_audio(data)


def glb(data: bytes) -> None:
    with contextlib.suppress(GltfError):
        read_glb_or_gltf(data)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "wav": wav,
    "router": router,
    "audio": audio,
    "glb": glb,
}


def main() -> None:
    if len(sys.argv) < 2 or sys.argv[1] not in TARGETS:
        sys.exit(f"usage: fuzz_atheris.py {{{','.join(TARGETS)}}} [libFuzzer flags]")
    target = TARGETS[sys.argv[1]]
    for seed in _SEEDS:  # the seeds must pass before fuzzing starts
        target(seed)
    atheris.Setup([sys.argv[0], *sys.argv[2:]], target)
    atheris.Fuzz()


if __name__ == "__main__":
    main()
