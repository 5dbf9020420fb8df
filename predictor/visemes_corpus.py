"""Speech with known phone timing for the viseme model, made here by speech synthesizers.

A training tool (run by :mod:`predictor.visemes_train`), not used at run time. No aligned human
corpus is in reach, so synthesizers that report when each phone starts make one:

- **espeak-ng** (Debian ``espeak-ng``; GPL-3.0-or-later), through ``libespeak-ng``'s synthesis
  callback with phoneme events (``espeakINITIALIZE_PHONEME_EVENTS``): many voice variants, rates
  and pitches. Its event for a stop comes at the release; the closure before it is silent audio
  the event list gives to the previous phone, so :func:`_move_closures` moves a stop's start back
  over the quiet frames before it (at most 120 ms).
- **Festival** (Debian ``festival``, ``festvox-kallpc16k``, ``festvox-kdlpc16k``,
  ``festvox-us-slt-hts``) with ``utt.save.segs`` (segment end times).
- **Flite** (Debian ``flite``: voices kal16, awb, rms, slt) with ``-psdur``.

Texts: sentence frames written for this project with random words from the SCOWL word list
(Debian ``wamerican``) in their slots; words are split into training and held-out sets by a hash,
so held-out texts share no content word with training texts. The two RAVDESS sentences' content
words are never drawn (RAVDESS is the human check).

Augmentation toward human speech (:func:`augment`): Praat ``Change gender`` (formants and pitch),
speed, room reverberation (exponentially decaying noise impulse responses), additive white or
pink noise, a spectral tilt and the level.
"""

from __future__ import annotations

import ctypes
import math
import random
import subprocess
import tempfile
import zlib
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from predictor.audio import ANALYSIS_RATE, read_audio, resample
from predictor.visemes import FRAME_RATE_HZ, VISEMES

FloatArray = npt.NDArray[np.float64]

WORDS = Path("/usr/share/dict/words")
#: Content words of the RAVDESS sentences (the human test), never used in synthetic texts.
RAVDESS_WORDS = frozenset({"kids", "dogs", "talking", "sitting", "door"})

# Sentence frames (function words and syntax); {} slots take random words.
FRAMES = (
    "The {} was {} by the {}.",
    "{} and {} are {} in the {}.",
    "We {} the {} before the {} came.",
    "Is the {} {} or {}?",
    "My {} {} {} with a {}.",
    "Please {} the {} to {} now.",
    "They {} {} on the {} {}.",
    "{} {} {}, {} {}.",
    "How {} is the {} of {}?",
    "She put her {} {} at the {}.",
    "Why would {} {} the {}?",
    "A {} {} should {} the {}.",
    "Only {} could {} {} {} today.",
    "Bring me {} {} and some {}.",
    "He thought of {}, {} and {}.",
    "Over the {} we found {} {}.",
    "If you {} the {}, {} will {}.",
    "Five {} {} about {} {}.",
    "Who made {} {} from {}?",
    "Maybe the {} will {} {} tomorrow.",
)


def vocabulary(held_out: bool) -> list[str]:
    """Words of the SCOWL list (lower-case letters, 2-11 long), the fifth with ``crc32 % 5 == 0``
    for held-out texts, the rest for training."""
    words = []
    for line in WORDS.read_text(encoding="utf-8", errors="replace").splitlines():
        w = line.strip()
        if not (2 <= len(w) <= 11 and w.isascii() and w.isalpha() and w.islower()):
            continue
        if w in RAVDESS_WORDS:
            continue
        if (zlib.crc32(w.encode()) % 5 == 0) == held_out:
            words.append(w)
    return words


def make_texts(n: int, seed: int, held_out: bool) -> list[str]:
    """``n`` sentences, reproducible from ``seed``."""
    rng = random.Random(seed)  # noqa: S311 - reproducible texts, not security
    words = vocabulary(held_out)
    out = []
    for _ in range(n):
        frame = rng.choice(FRAMES)
        slots = frame.count("{}")
        text = frame.format(*(rng.choice(words) for _ in range(slots)))
        out.append(text[0].upper() + text[1:])
    return out


# ---------------------------------------------------------------- phones to visemes
# Oculus viseme of each phone: espeak-ng's English mnemonics and the CMU / Festival radio set.
# Diphthongs are two visemes (the first half and the second), "h" takes the next phone's shape.
_V = {
    # silence
    "_": "sil",
    "_:": "sil",
    "_!": "sil",
    "_|": "sil",
    "pau": "sil",
    "h#": "sil",
    "brth": "sil",
    "ssil": "sil",
    # consonants (both sets)
    "p": "PP",
    "b": "PP",
    "m": "PP",
    "f": "FF",
    "v": "FF",
    "T": "TH",
    "D": "TH",
    "th": "TH",
    "dh": "TH",
    "t": "DD",
    "d": "DD",
    "t#": "DD",
    "d#": "DD",
    "dx": "DD",
    "?": "DD",
    "k": "kk",
    "g": "kk",
    "N": "kk",
    "ng": "kk",
    "x": "kk",
    "tS": "CH",
    "dZ": "CH",
    "S": "CH",
    "Z": "CH",
    "ch": "CH",
    "jh": "CH",
    "sh": "CH",
    "zh": "CH",
    "s": "SS",
    "z": "SS",
    "n": "nn",
    "l": "nn",
    "n-": "nn",
    "l-": "nn",
    "L": "nn",
    "el": "nn",
    "en": "nn",
    "em": "PP",
    "r": "RR",
    "r-": "RR",
    "3:": "RR",
    "3": "RR",
    "er": "RR",
    "axr": "RR",
    "@r": "RR",
    "j": "I",
    "y": "I",
    "w": "U",
    "W": "U",
    # espeak-ng vowels
    "a": "aa",
    "A:": "aa",
    "A": "aa",
    "V": "aa",
    "a#": "aa",
    "aa": "aa",
    "A#": "aa",
    "E": "E",
    "@": "E",
    "@2": "E",
    "@5": "E",
    "@-": "E",
    "e": "E",
    "e#": "E",
    "I": "I",
    "I2": "I",
    "I#": "I",
    "i": "I",
    "i:": "I",
    "i@3": "I",
    "0": "O",
    "O:": "O",
    "O": "O",
    "o": "O",
    "0#": "O",
    "U": "U",
    "u:": "U",
    "u": "U",
    "U#": "U",
    # radio vowels
    "ae": "aa",
    "ah": "aa",
    "ax": "E",
    "eh": "E",
    "ih": "I",
    "iy": "I",
    "ao": "O",
    "uh": "U",
    "uw": "U",
    "t2": "DD",
    "O2": "O",
}
_DIPHTHONGS = {
    "aI": ("aa", "I"),
    "aU": ("aa", "U"),
    "eI": ("E", "I"),
    "oU": ("O", "U"),
    "OI": ("O", "I"),
    "aI@": ("aa", "E"),
    "aU@": ("aa", "E"),
    "A@": ("aa", "RR"),
    "O@": ("O", "RR"),
    "o@": ("O", "RR"),
    "e@": ("E", "RR"),
    "i@": ("I", "RR"),
    "U@": ("U", "RR"),
    "@L": ("E", "nn"),
    "i@3": ("I", "E"),
    "aI3": ("aa", "RR"),
    "ay": ("aa", "I"),
    "aw": ("aa", "U"),
    "ey": ("E", "I"),
    "ow": ("O", "U"),
    "oy": ("O", "I"),
}
_NEXT = frozenset({"h", "hh", "hw"})
#: espeak-ng's palatalisation mark: no sound of its own, part of the phone before it.
_ATTACH = frozenset({";"})


class UnknownPhoneError(ValueError):
    """A synthesizer reported a phone this table does not map (the table needs a line)."""


@dataclass(frozen=True)
class Segment:
    """One labelled stretch: ``start``, ``end`` in seconds, ``viseme`` name."""

    start: float
    end: float
    viseme: str


def to_visemes(phones: Sequence[tuple[float, float, str]]) -> list[Segment]:
    """Phone segments ``(start, end, phone)`` to viseme segments (see the table above)."""
    out: list[Segment] = []
    pending: list[tuple[float, float]] = []  # "h" waiting for the next phone's shape
    for start, end, phone in phones:
        if end <= start:
            continue
        if phone in _NEXT:
            pending.append((start, end))
            continue
        if phone in _ATTACH:
            if out:
                out[-1] = Segment(out[-1].start, end, out[-1].viseme)
            continue
        if phone in _DIPHTHONGS:
            first, second = _DIPHTHONGS[phone]
            mid = (start + end) / 2.0
            parts = [(start, mid, first), (mid, end, second)]
        elif phone in _V:
            parts = [(start, end, _V[phone])]
        else:
            raise UnknownPhoneError(f"no viseme for phone {phone!r}")
        for s, e in pending:
            out.append(Segment(s, e, parts[0][2] if parts[0][2] != "sil" else "sil"))
        pending = []
        out.extend(Segment(s, e, v) for s, e, v in parts)
    out.extend(Segment(s, e, "sil") for s, e in pending)
    return out


def frame_labels(
    segments: Sequence[Segment], n_frames: int
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Viseme index of each 10 ms frame (at ``i / 100`` s; silence outside the segments) and its
    distance to the nearest segment boundary, seconds."""
    t = np.arange(n_frames) / FRAME_RATE_HZ
    labels = np.zeros(n_frames, np.int64)
    bounds = [0.0]
    for seg in segments:
        labels[(t >= seg.start) & (t < seg.end)] = VISEMES.index(seg.viseme)
        bounds += [seg.start, seg.end]
    b = np.unique(np.asarray(bounds))
    pos = np.searchsorted(b, t)
    left = np.abs(t - b[np.clip(pos - 1, 0, len(b) - 1)])
    right = np.abs(b[np.clip(pos, 0, len(b) - 1)] - t)
    return labels, np.minimum(left, right)


# ---------------------------------------------------------------- synthesizers
@dataclass(frozen=True)
class Voice:
    """One synthesizer voice: ``engine`` (espeak, festival, flite), its ``name``, the
    ``speaker`` it is recorded from (voices of one speaker stay on one side of the split)."""

    engine: str
    name: str
    speaker: str


@dataclass(frozen=True)
class Utterance:
    """Synthesized speech at :data:`ANALYSIS_RATE` with its phone segments."""

    samples: FloatArray
    phones: tuple[tuple[float, float, str], ...]
    voice: Voice
    text: str


_ESPEAK_CALLBACK = ctypes.CFUNCTYPE(
    ctypes.c_int, ctypes.POINTER(ctypes.c_short), ctypes.c_int, ctypes.c_void_p
)


class _EspeakId(ctypes.Union):
    _fields_ = (("number", ctypes.c_int), ("name", ctypes.c_char_p), ("string", ctypes.c_char * 8))


class _EspeakEvent(ctypes.Structure):
    # espeak_EVENT of speak_lib.h
    _fields_ = (
        ("type", ctypes.c_int),
        ("unique_identifier", ctypes.c_uint),
        ("text_position", ctypes.c_int),
        ("length", ctypes.c_int),
        ("audio_position", ctypes.c_int),
        ("sample", ctypes.c_int),
        ("user_data", ctypes.c_void_p),
        ("id", _EspeakId),
    )


_EVENT_PHONEME = 7  # espeakEVENT_PHONEME
_EVENT_END = 0  # espeakEVENT_LIST_TERMINATED
_PARAM = {"rate": 1, "volume": 2, "pitch": 3, "range": 4}


class Espeak:
    """libespeak-ng in this process, synchronous, with phoneme events."""

    def __init__(self) -> None:
        self._lib = ctypes.CDLL("libespeak-ng.so.1")
        # AUDIO_OUTPUT_SYNCHRONOUS = 2; option 1 = espeakINITIALIZE_PHONEME_EVENTS
        self.rate = int(self._lib.espeak_Initialize(2, 200, None, 1))
        if self.rate <= 0:
            raise RuntimeError("espeak-ng did not initialise")
        self._chunks: list[npt.NDArray[np.int16]] = []
        self._events: list[tuple[int, str]] = []
        self._cb = _ESPEAK_CALLBACK(self._callback)
        self._lib.espeak_SetSynthCallback(self._cb)

    def _callback(self, wav: ctypes._Pointer[ctypes.c_short], n: int, events: int) -> int:
        if n > 0:
            self._chunks.append(np.ctypeslib.as_array(wav, shape=(n,)).copy())
        ev = ctypes.cast(events, ctypes.POINTER(_EspeakEvent))
        i = 0
        while ev[i].type != _EVENT_END:
            if ev[i].type == _EVENT_PHONEME:
                self._events.append((ev[i].sample, ev[i].id.string.decode("ascii", "replace")))
            i += 1
        return 0

    def synth(
        self, text: str, voice: str, rate: int, pitch: int, pitch_range: int
    ) -> tuple[FloatArray, list[tuple[float, float, str]]]:
        """Samples at :data:`ANALYSIS_RATE` and phone segments of ``text``."""
        if self._lib.espeak_SetVoiceByName(voice.encode()) != 0:
            raise RuntimeError(f"espeak-ng has no voice {voice!r}")
        for key, value in (("rate", rate), ("pitch", pitch), ("range", pitch_range)):
            self._lib.espeak_SetParameter(_PARAM[key], value, 0)
        self._chunks, self._events = [], []
        data = text.encode() + b"\0"
        self._lib.espeak_Synth(data, len(data), 0, 0, 0, 0, None, None)
        x = np.concatenate(self._chunks).astype(np.float64) / 32768.0 if self._chunks else None
        if x is None:
            return np.zeros(0), []
        starts = [(s / self.rate, p) for s, p in self._events]
        total = len(x) / self.rate
        phones = [
            (s, starts[k + 1][0] if k + 1 < len(starts) else total, p)
            for k, (s, p) in enumerate(starts)
        ]
        phones = [(0.0, phones[0][0], "_"), *phones] if phones and phones[0][0] > 0 else phones
        y = resample(x, self.rate)
        return y, _move_closures(y, phones)


_STOPS = frozenset({"p", "b", "t", "d", "k", "g", "tS", "dZ", "t#", "d#"})


def _move_closures(
    samples: FloatArray, phones: list[tuple[float, float, str]]
) -> list[tuple[float, float, str]]:
    """Give each stop the quiet closure before its release (espeak-ng reports the release).

    The stop's start moves back over the 5 ms frames that are 12 dB or more under the previous
    phone's median level, at most 120 ms, never before the previous phone's first quarter.
    """
    hop = ANALYSIS_RATE // 200
    n = len(samples) // hop
    if n == 0:
        return phones
    level = 10 * np.log10(np.mean(samples[: n * hop].reshape(n, hop) ** 2, axis=1) + 1e-10)
    out = list(phones)
    for k in range(1, len(out)):
        s, e, p = out[k]
        ps, pe, pp = out[k - 1]
        if p not in _STOPS or pp.startswith("_"):
            continue
        a, b = int(ps * 200), min(int(pe * 200), n)
        if b - a < 2:
            continue
        threshold = float(np.median(level[a:b])) - 12.0
        limit = max(ps + (pe - ps) / 4, s - 0.12)
        j = min(int(s * 200), n) - 1
        while j >= 0 and j / 200 >= limit and level[j] < threshold:
            j -= 1
        new_start = (j + 1) / 200
        if new_start < s:
            out[k - 1] = (ps, new_start, pp)
            out[k] = (new_start, e, p)
    return out


def festival_batch(
    texts: Sequence[str], voice: str, stretch: Sequence[float]
) -> list[tuple[FloatArray, list[tuple[float, float, str]]]]:
    """Festival, one process for the batch; ``voice`` is a voice function name without
    ``voice_`` (``kal_diphone``)."""
    with tempfile.TemporaryDirectory() as tmp:
        lines = [f"(voice_{voice})"]
        for k, (text, st) in enumerate(zip(texts, stretch, strict=True)):
            safe = text.replace("\\", " ").replace('"', " ")
            lines += [
                f"(Parameter.set 'Duration_Stretch {st:.3f})",
                f'(set! utt (SynthText "{safe}"))',
                f'(utt.save.wave utt "{tmp}/{k}.wav" \'riff)',
                f'(utt.save.segs utt "{tmp}/{k}.segs")',
            ]
        script = Path(tmp) / "batch.scm"
        script.write_text("\n".join(lines) + "\n")
        subprocess.run(  # noqa: S603 - the Debian program on PATH, our own script
            ["festival", "-b", str(script)],  # noqa: S607
            check=True,
            capture_output=True,
            timeout=600,
        )
        out = []
        for k in range(len(texts)):
            audio = read_audio(Path(tmp) / f"{k}.wav")
            phones = []
            prev = 0.0
            for line in (Path(tmp) / f"{k}.segs").read_text().splitlines():
                parts = line.split()
                if len(parts) != 3 or parts[0] == "#":
                    continue
                end = float(parts[0])
                phones.append((prev, end, parts[2]))
                prev = end
            out.append((audio.samples, phones))
        return out


def flite(
    text: str, voice: str, stretch: float, f0_mean: float
) -> tuple[FloatArray, list[tuple[float, float, str]]]:
    """Flite with ``-psdur`` (phone:end-time pairs on stdout)."""
    with tempfile.TemporaryDirectory() as tmp:
        wav = Path(tmp) / "out.wav"
        args = ["flite", "-voice", voice, "-psdur", "--setf", f"duration_stretch={stretch:.3f}"]
        args += ["--setf", f"int_f0_target_mean={f0_mean:.1f}", "-t", text, "-o", str(wav)]
        res = subprocess.run(args, check=True, capture_output=True, text=True, timeout=120)  # noqa: S603
        audio = read_audio(wav)
    phones = []
    prev = 0.0
    for item in res.stdout.split():
        if ":" not in item:
            continue
        phone, _, end_s = item.rpartition(":")
        end = float(end_s)
        phones.append((prev, end, phone))
        prev = end
    return audio.samples, phones


#: Voices, by engine; ``speaker`` groups voices recorded from one person.
ESPEAK_TRAIN = tuple(
    Voice("espeak", f"{base}+{variant}", f"espeak-{variant}")
    for base in ("en-us", "en")
    for variant in ("m1", "m2", "m3", "m6", "f1", "f2", "f4", "klatt2", "klatt4", "Andy", "Annie")
)
ESPEAK_TEST = tuple(
    Voice("espeak", f"en-us+{variant}", f"espeak-{variant}")
    for variant in ("m5", "m7", "f3", "f5", "klatt3", "Alicia")
)
TRAIN_VOICES = (
    *ESPEAK_TRAIN,
    Voice("festival", "kal_diphone", "kal"),
    Voice("festival", "cmu_us_slt_arctic_hts", "slt"),
    Voice("flite", "kal16", "kal"),
    Voice("flite", "slt", "slt"),
    Voice("flite", "rms", "rms"),
)
TEST_VOICES = (
    *ESPEAK_TEST,
    Voice("festival", "ked_diphone", "ked"),
    Voice("flite", "awb", "awb"),
)


def synthesize(voices: Sequence[Voice], texts: Sequence[str], seed: int) -> Iterator[Utterance]:
    """Each text once, voices in turn, with random rate and pitch (reproducible from ``seed``).
    Festival texts are synthesised in batches per voice."""
    rng = random.Random(seed)  # noqa: S311 - reproducible voices, not security
    espeak: Espeak | None = None
    plan = [(voices[k % len(voices)], text) for k, text in enumerate(texts)]
    fest: dict[str, list[tuple[int, str, float]]] = {}
    for k, (voice, text) in enumerate(plan):
        if voice.engine == "espeak":
            espeak = espeak or Espeak()
            x, phones = espeak.synth(
                text,
                voice.name,
                rate=rng.randint(120, 230),
                pitch=rng.randint(25, 75),
                pitch_range=rng.randint(20, 90),
            )
            yield Utterance(x, tuple(phones), voice, text)
        elif voice.engine == "flite":
            x, phones = flite(text, voice.name, rng.uniform(0.8, 1.3), rng.uniform(90, 190))
            yield Utterance(x, tuple(phones), voice, text)
        else:
            fest.setdefault(voice.name, []).append((k, text, rng.uniform(0.8, 1.3)))
    for name, items in fest.items():
        voice = next(v for v in voices if v.name == name)
        for start in range(0, len(items), 50):
            batch = items[start : start + 50]
            results = festival_batch([t for _, t, _ in batch], name, [s for _, _, s in batch])
            for (_, text, _), (x, phones) in zip(batch, results, strict=True):
                yield Utterance(x, tuple(phones), voice, text)


# ---------------------------------------------------------------- augmentation
def _reverb(x: FloatArray, rng: np.random.Generator) -> FloatArray:
    from scipy.signal import fftconvolve

    rt60 = rng.uniform(0.15, 0.7)
    n = int(rt60 * ANALYSIS_RATE)
    t = np.arange(n) / ANALYSIS_RATE
    ir = rng.standard_normal(n) * np.exp(-6.9 * t / rt60)
    ir[0] = 0.0
    direct = np.zeros(n)
    direct[0] = 1.0
    wet = rng.uniform(0.2, 0.7)
    ir = direct + wet * ir / max(np.sqrt(np.sum(ir**2)), 1e-9)
    y = fftconvolve(x, ir)[: len(x)]
    return np.asarray(y, np.float64)


def _noise(x: FloatArray, rng: np.random.Generator) -> FloatArray:
    snr_db = rng.uniform(8.0, 35.0)
    noise = rng.standard_normal(len(x))
    if rng.random() < 0.5:  # pink: 1/f power by a spectral weighting
        spec = np.fft.rfft(noise)
        f = np.arange(len(spec), dtype=np.float64)
        spec /= np.sqrt(np.maximum(f, 1.0))
        noise = np.fft.irfft(spec, len(x))
    loud = np.abs(x) > 0.01 * np.max(np.abs(x)) if x.any() else np.ones(len(x), bool)
    speech_power = float(np.mean(x[loud] ** 2)) if loud.any() else 1.0
    noise_power = max(float(np.mean(noise**2)), 1e-20)
    noise *= math.sqrt(speech_power / 10 ** (snr_db / 10) / noise_power)
    return np.asarray(x + noise, np.float64)


def _tilt(x: FloatArray, rng: np.random.Generator) -> FloatArray:
    from scipy.signal import lfilter

    a = rng.uniform(-0.6, 0.6)  # first-order tilt: brighter (a < 0) or darker (a > 0) microphone
    return np.asarray(lfilter([1.0 - abs(a)], [1.0, -a], x), np.float64)


def augment(
    utt: Utterance, rng: np.random.Generator
) -> tuple[FloatArray, tuple[tuple[float, float, str], ...], str]:
    """A voice-shifted, room-coloured, noisy copy of ``utt``; returns samples, phones (times
    scaled when the speed changes) and a short description of what was done."""
    from predictor.augment import change_gender, speed_perturb

    x = utt.samples
    phones = utt.phones
    done = []
    if rng.random() < 0.7:
        formant = float(rng.uniform(0.85, 1.2))
        pitch = float(rng.uniform(0.75, 1.35))
        x = change_gender(x, ANALYSIS_RATE, formant, pitch)
        done.append(f"gender{formant:.2f}p{pitch:.2f}")
    if rng.random() < 0.3:
        speed = float(rng.uniform(0.9, 1.12))
        x = speed_perturb(x, speed)
        phones = tuple((s / speed, e / speed, p) for s, e, p in phones)
        done.append(f"speed{speed:.2f}")
    if rng.random() < 0.5:
        x = _reverb(x, rng)
        done.append("reverb")
    if rng.random() < 0.5:
        x = _tilt(x, rng)
        done.append("tilt")
    if rng.random() < 0.6:
        x = _noise(x, rng)
        done.append("noise")
    peak = float(np.max(np.abs(x))) if x.size else 0.0
    gain = 10 ** (rng.uniform(-26.0, -1.0) / 20) / max(peak, 1e-9)
    return x * gain, phones, "+".join(done) or "level"
