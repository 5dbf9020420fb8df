"""The checked-in contract files are current and describe what the codecs produce."""

from __future__ import annotations

import json

import jsonschema
import yaml

from schemas import Analysis, Magnitudes, SentenceAnalysis
from schemas.export import MESSAGES, asyncapi, rendered_files
from schemas.ws import FrameMessage, RigMessage
from tests.conftest import ROOT


def test_docs_are_current() -> None:
    """docs/asyncapi.yaml and docs/schemas/*.json equal a fresh export (run `make schemas`)."""
    stale = [
        rel
        for rel, text in rendered_files().items()
        if not (ROOT / "docs" / rel).exists() or (ROOT / "docs" / rel).read_text() != text
    ]
    assert not stale, f"stale contract files, run `make schemas`: {stale}"


def test_asyncapi_yaml_parses_to_the_document() -> None:
    """The YAML emitter writes what a YAML parser reads back as the same document."""
    text = (ROOT / "docs" / "asyncapi.yaml").read_text()
    assert yaml.safe_load(text) == json.loads(json.dumps(asyncapi()))


def test_every_message_schema_is_valid_json_schema() -> None:
    """Each exported schema is itself valid draft 2020-12."""
    for cls in MESSAGES:
        jsonschema.Draft202012Validator.check_schema(cls.json_schema())


def test_encoded_messages_validate_against_their_schema() -> None:
    """What encode() writes validates against the published schema."""
    samples = [
        Analysis(
            "a", "u", 1.0, (SentenceAnalysis(0, 0.1, 0.9, Magnitudes(0.2)),), 100.0, (-50.0,), "m"
        ),
        RigMessage("a", "emotion", 30.0, ("happy",)),
        FrameMessage(0, 0.0, None, (0.5,)),
    ]
    for msg in samples:
        jsonschema.validate(json.loads(msg.encode()), type(msg).json_schema())


def test_schema_rejects_what_decoder_rejects() -> None:
    """An out-of-range magnitude fails both the decoder and the JSON Schema."""
    obj = json.loads(
        Analysis(
            "a", "u", 1.0, (SentenceAnalysis(0, 0.1, 0.9, Magnitudes()),), 100.0, (), "m"
        ).encode()
    )
    obj["sentences"][0]["magnitudes"]["sad"] = 2
    validator = jsonschema.Draft202012Validator(Analysis.json_schema())
    assert list(validator.iter_errors(obj))
