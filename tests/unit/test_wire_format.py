"""The wire format lives in schemas: published rounding, topic building and parsing, and a check
on the source that no other package spells a topic itself."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from schemas import (
    Analysis,
    FrameMessage,
    Magnitudes,
    OutputMatch,
    SchemaError,
    SentenceAnalysis,
    Topics,
    rounding,
)
from tests.conftest import ROOT

finite = st.floats(min_value=0.0, max_value=1e4, allow_nan=False)
unit = st.floats(min_value=0.0, max_value=1.0, allow_nan=False)


@given(finite)
def test_rounding_is_idempotent(x: float) -> None:
    """Rounding a published number again changes nothing (re-encoding gives the same bytes)."""
    for f in (rounding.seconds, rounding.magnitude, rounding.weight, rounding.level_db):
        assert f(f(x)) == f(x)


@given(st.tuples(finite, finite), st.lists(unit, min_size=5, max_size=5))
def test_published_sentence_is_what_a_decoder_gets(
    span: tuple[float, float], mags: list[float]
) -> None:
    """SentenceAnalysis.published() equals the sentence after an analysis encode/decode round trip,
    so an engine fed the published copy and one fed the decoded message agree exactly."""
    start, end = sorted(span)
    sentence = SentenceAnalysis(0, start, end, Magnitudes(*mags))
    analysis = Analysis("a", "u", end + 1.0, (sentence,), 100.0, (-20.123456,), "m")
    decoded = Analysis.decode(analysis.encode())
    assert decoded.sentences[0] == sentence.published()
    assert decoded.envelope_db == (rounding.level_db(-20.123456),)


def test_frame_codec_rounds_through_the_rule() -> None:
    """Frame times and weights carry the decimals schemas.rounding states."""
    frame = FrameMessage(1, 1.234567891, None, (0.123456789, 1.0))
    body = frame.to_json()
    assert body["t"] == rounding.seconds(1.234567891) == 1.2346
    assert body["weights"] == [rounding.weight(0.123456789), 1.0]


def test_output_topics_parse_back() -> None:
    """Every output topic the builder makes parses back to its kind and agent; others do not."""
    topics = Topics("site/eca")
    for kind in ("emotion", "emotionml", "analysis", "error"):
        built = getattr(topics, kind)("robot")
        assert topics.parse_output(built) == OutputMatch(kind, "robot")  # type: ignore[arg-type]
        assert topics.output_filter(kind) == f"site/eca/+/{kind}"  # type: ignore[arg-type]
    assert topics.is_analysis("site/eca/robot/analysis")
    for other in (
        "site/eca/robot/utterance/u/wav",
        "site/eca/robot/other",
        "site/eca/_bridge/b1/status",
        "eca/robot/analysis",
        "site/eca//analysis",
    ):
        assert topics.parse_output(other) is None, other


def test_error_topic_for_any_agent() -> None:
    """A rejection goes to the agent's error topic, or the bridge's own when the id cannot be a
    topic level (or is unknown)."""
    topics = Topics()
    assert topics.error_for("robot", "b1") == "eca/robot/error"
    assert topics.error_for("a/b", "b1") == topics.bridge_error("b1") == "eca/_bridge/b1/error"
    assert topics.error_for(None, "b1") == "eca/_bridge/b1/error"
    with pytest.raises(SchemaError):
        topics.bridge_error("b/1")


def test_raw_ids_of_rejected_topics() -> None:
    """The ids of a topic that parse() rejects are read as given, Hermes included."""
    topics = Topics("eca")
    assert topics.raw_ids("eca/a+b/utterance/u#1/wav") == ("a+b", "u#1")
    assert topics.raw_ids("hermes/audioServer/site+/playBytes/r1") == ("site+", "r1")
    assert topics.raw_ids("eca") == (None, None)


#: Topic spellings that belong in schemas.topics only.
_TOPIC_SPELLING = re.compile(
    r"/utterance/|/_bridge/|hermes/audioServer|\+/(analysis|error|emotion)\b|^/(analysis|error)$"
)


def _string_literals(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    docstrings = {
        id(node.body[0].value)
        for node in ast.walk(tree)
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
        and node.body
        and isinstance(node.body[0], ast.Expr)
        and isinstance(node.body[0].value, ast.Constant)
    }
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.JoinedStr):
            text = "".join(v.value if isinstance(v, ast.Constant) else "{}" for v in node.values)
            found.append((node.lineno, str(text)))
        elif (
            isinstance(node, ast.Constant)
            and isinstance(node.value, str)
            and id(node) not in docstrings
        ):
            found.append((node.lineno, node.value))
    return found


@pytest.mark.parametrize("package", ["agent_bridge", "predictor", "morph_gpu", "bench"])
def test_no_topic_is_spelt_outside_schemas(package: str) -> None:
    """Code outside schemas builds and parses topics with schemas.Topics, never by hand."""
    spelt = [
        f"{path.relative_to(ROOT)}:{line}: {text!r}"
        for path in sorted((ROOT / package).rglob("*.py"))
        for line, text in _string_literals(path)
        if _TOPIC_SPELLING.search(text)
    ]
    assert not spelt, "\n".join(spelt)
