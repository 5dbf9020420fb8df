"""``emomorph predict FILE...``: per-sentence and per-file emotion magnitudes of audio files."""

from __future__ import annotations

import argparse
import json
from functools import partial
from pathlib import Path
from typing import Any

from agent_bridge.commands._output import file_failed, plot_path, write_plot
from agent_bridge.commands._output import say as _say

NAME = "predict"
HELP = "per-sentence and per-file emotion magnitudes of audio files"
ORDER = 30


def register(parser: argparse.ArgumentParser) -> None:
    """Arguments of ``emomorph predict``."""
    parser.add_argument("files", nargs="+", metavar="FILE", help="audio files (WAV, FLAC, ...)")
    parser.add_argument(
        "--json", action="store_true", help="one JSON object per line per file, in input order"
    )
    parser.add_argument(
        "--speaker",
        default="speaker",
        metavar="NAME",
        help="speaker of the files, for --adapt (default: one speaker)",
    )
    parser.add_argument(
        "--adapt",
        action="store_true",
        help="adapt to the speaker: statistics accumulate over the files in order",
    )
    parser.add_argument("--model", metavar="PATH", help="model file (default: the shipped one)")
    parser.add_argument(
        "--xml",
        choices=("emotionml", "tags"),
        help="instead of the table: a W3C EmotionML document per file, or the paper's "
        "<emotion sent=... .../> tags",
    )
    parser.add_argument(
        "--plot",
        metavar="OUT.png",
        help="also draw each file's sentence magnitudes and animation curves (needs matplotlib); "
        "with several files their number is added: OUT-1.png, OUT-2.png, ...",
    )
    parser.add_argument(
        "--profile",
        default="arkit",
        metavar="NAME|FILE",
        help="rig profile whose weights --plot draws: emotion, arkit, vrm or a profile file "
        "(default: arkit)",
    )


def file_result(path: str, analysis: Any) -> dict[str, Any]:
    """The JSON line of one file: sentences and the duration-weighted mean magnitudes."""
    from schemas import EMOTIONS, rounding

    sentences = [
        {
            "start": rounding.seconds(s.start),
            "end": rounding.seconds(s.end),
            "magnitudes": s.magnitudes.to_json(),
        }
        for s in analysis.sentences
    ]
    weights = [s.end - s.start for s in analysis.sentences]
    total = sum(weights)
    overall = {
        e: rounding.magnitude(
            sum(
                w * getattr(s.magnitudes, e)
                for w, s in zip(weights, analysis.sentences, strict=True)
            )
            / total
        )
        if total > 0
        else 0.0
        for e in EMOTIONS
    }
    return {
        "file": path,
        "duration": rounding.seconds(analysis.duration),
        "no_speech": analysis.no_speech,
        "sentences": sentences,
        "magnitudes": overall,
    }


def _table_rows(result: dict[str, Any]) -> list[str]:
    from schemas import EMOTIONS

    def row(label: str, mags: dict[str, float]) -> str:
        top = max(EMOTIONS, key=lambda e: mags[e])
        cells = "".join(f"{mags[e]:>10.2f}" for e in EMOTIONS)
        return f"  {label:<16}{cells}   {top if mags[top] > 0 else '-'}"

    lines = [
        f"{result['file']}  ({result['duration']:.2f} s"
        + (", no speech)" if result["no_speech"] else ")")
    ]
    lines += [
        row(f"{s['start']:.2f}-{s['end']:.2f} s", s["magnitudes"]) for s in result["sentences"]
    ]
    lines.append(row("file", result["magnitudes"]))
    return lines


def run(args: argparse.Namespace) -> int:
    """Predict every file; errors are reported per file and make the exit status 1."""
    from predictor import PredictorError, extract_audio, load_model, new_adapter, predict
    from predictor.api import load_default_model
    from schemas import EMOTIONS, EmotionMLDocument, paper_tags

    try:
        model = load_model(args.model) if args.model else load_default_model()
    except PredictorError as exc:
        _say(f"emomorph predict: {exc}", err=True)
        return 2
    adapter = new_adapter(model) if args.adapt else None
    plot_profile = None
    if args.plot:
        import importlib.util

        from agent_bridge.animation import ProfileError, load_profile

        if importlib.util.find_spec("matplotlib") is None:
            _say(
                "emomorph predict: --plot needs matplotlib (pip install 'emomorph[plot]')", err=True
            )
            return 2
        try:
            plot_profile = load_profile(args.profile)
        except ProfileError as exc:
            _say(f"emomorph predict: --profile: {exc}", err=True)
            return 2
    status = 0
    if not args.json and not args.xml:
        _say(f"model {model.id}" + (f", adapting to {args.speaker!r}" if adapter else ""))
        _say(f"  {'sentence':<16}" + "".join(f"{e:>10}" for e in EMOTIONS) + "   top")
    for index, path in enumerate(args.files):
        try:
            data = Path(path).read_bytes()
            extraction = extract_audio(data, name=path)
            analysis = predict(
                extraction,
                agent=args.speaker,
                utterance=f"file-{index}",
                model=model,
                adapter=adapter,
            )
        except (OSError, PredictorError) as exc:
            status = 1
            file_failed(path, exc, as_json=args.json)
            continue
        result = file_result(path, analysis)
        if args.json:
            _say(json.dumps(result))
        elif args.xml == "emotionml":
            doc = EmotionMLDocument(args.speaker, f"file-{index}", analysis.sentences)
            _say(doc.encode().decode("utf-8"))
        elif args.xml == "tags":
            _say(f"<!-- {path} -->\n{paper_tags(analysis.sentences)}")
        else:
            _say("\n".join(_table_rows(result)))
        if plot_profile is not None:
            from agent_bridge.animation.plot import plot_utterance

            out = plot_path(args.plot, index, len(args.files))
            draw = partial(plot_utterance, analysis, profile=plot_profile)
            if not write_plot(draw, out, path):
                status = 1
    return status
