"""W3C EmotionML 1.0 documents and the paper's per-sample XML tag.

EmotionML (https://www.w3.org/TR/emotionml/) with the "big6" category vocabulary
(http://www.w3.org/TR/emotion-voc/xml#big6): one ``<emotion>`` per sentence, its time span as
``start``/``end`` in milliseconds relative to the utterance (``expressed-through="voice"``), and one
``<category name=… value=…/>`` per emotion. The paper's own form is a flat tag per sample,
``<emotion sent="1" happy="0.12" sad="…" angry="…" afraid="…" surprised="…"/>``.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from dataclasses import dataclass

from schemas import rounding
from schemas.errors import SchemaError
from schemas.messages import EMOTIONS, Magnitudes, SentenceAnalysis

EMOTIONML_NS = "http://www.w3.org/2009/10/emotionml"
BIG6_VOCABULARY = "http://www.w3.org/TR/emotion-voc/xml#big6"
#: Our emotion names to big6 category names.
BIG6_NAMES: dict[str, str] = {
    "happy": "happiness",
    "sad": "sadness",
    "angry": "anger",
    "afraid": "fear",
    "surprised": "surprise",
}
_FROM_BIG6 = {v: k for k, v in BIG6_NAMES.items()}
#: Largest EmotionML document parsed (a security limit).
MAX_EMOTIONML_BYTES = 1 << 20


@dataclass(frozen=True)
class EmotionMLDocument:
    """One utterance's sentences as EmotionML."""

    agent: str
    utterance: str
    sentences: tuple[SentenceAnalysis, ...]

    def encode(self) -> bytes:
        """The document as UTF-8 XML bytes."""
        ET.register_namespace("", EMOTIONML_NS)
        root = ET.Element(
            f"{{{EMOTIONML_NS}}}emotionml", {"version": "1.0", "category-set": BIG6_VOCABULARY}
        )
        info = ET.SubElement(root, f"{{{EMOTIONML_NS}}}info")
        info.set("agent", self.agent)
        info.set("utterance", self.utterance)
        for s in self.sentences:
            em = ET.SubElement(
                root,
                f"{{{EMOTIONML_NS}}}emotion",
                {
                    "id": f"s{s.index}",
                    "expressed-through": "voice",
                    "start": str(round(s.start * 1000)),
                    "end": str(round(s.end * 1000)),
                    "time-ref-uri": f"#{self.utterance}",
                },
            )
            for name, value in zip(EMOTIONS, s.magnitudes.as_tuple(), strict=True):
                ET.SubElement(
                    em,
                    f"{{{EMOTIONML_NS}}}category",
                    {"name": BIG6_NAMES[name], "value": f"{value:.{rounding.MAGNITUDE_DECIMALS}f}"},
                )
        xml: bytes = ET.tostring(root, encoding="utf-8", xml_declaration=True)
        return xml

    @classmethod
    def decode(cls, payload: bytes) -> EmotionMLDocument:
        """Parse a document written by :meth:`encode`.

        Raises:
            SchemaError: not XML, not EmotionML, or values out of range.
        """
        if len(payload) > MAX_EMOTIONML_BYTES:
            raise SchemaError("EmotionML document over the size limit")
        if b"<!DOCTYPE" in payload or b"<!ENTITY" in payload:
            raise SchemaError("EmotionML with a DOCTYPE or ENTITY is not accepted")
        try:
            root = ET.fromstring(payload)  # noqa: S314 - DTDs rejected above, size bounded
        except ET.ParseError as exc:
            raise SchemaError(f"EmotionML is not XML: {exc}") from None
        ns = f"{{{EMOTIONML_NS}}}"
        if root.tag != f"{ns}emotionml":
            raise SchemaError("root element is not emotionml")
        info = root.find(f"{ns}info")
        agent = info.get("agent", "") if info is not None else ""
        utterance = info.get("utterance", "") if info is not None else ""
        sentences = []
        for i, em in enumerate(root.findall(f"{ns}emotion")):
            values = dict.fromkeys(EMOTIONS, 0.0)
            for cat in em.findall(f"{ns}category"):
                name = _FROM_BIG6.get(cat.get("name", ""))
                if name is None:
                    raise SchemaError(f"emotion[{i}]: unknown category {cat.get('name')!r}")
                try:
                    values[name] = float(cat.get("value", "nan"))
                except ValueError:
                    raise SchemaError(f"emotion[{i}].{name}: value is not a number") from None
            try:
                start = float(em.get("start", "0")) / 1000
                end = float(em.get("end", "0")) / 1000
            except ValueError:
                raise SchemaError(f"emotion[{i}]: start/end are not numbers") from None
            if not (math.isfinite(start) and math.isfinite(end)):
                raise SchemaError(f"emotion[{i}]: start/end must be finite")
            sentences.append(SentenceAnalysis(i, start, end, Magnitudes(**values)))
        return cls(agent, utterance, tuple(sentences))


def paper_tags(sentences: Sequence[SentenceAnalysis]) -> str:
    """The paper's flat XML form: one ``<emotion sent=… …/>`` line per sentence, 1-based."""
    lines = []
    for s in sentences:
        attrs = " ".join(
            f'{e}="{v:.3f}"' for e, v in zip(EMOTIONS, s.magnitudes.as_tuple(), strict=True)
        )
        lines.append(f'<emotion sent="{s.index + 1}" {attrs}/>')
    return "\n".join(lines)
