"""The one error of :mod:`schemas`.

``SchemaError`` (a ``ValueError``) means the peer sent something invalid: a payload that is not
JSON, a field of the wrong type or range, a bad identifier in a topic. Callers at the network edge
catch it, publish an error event and drop that input; it never means a bug in emomorph.
"""

from __future__ import annotations


class SchemaError(ValueError):
    """An input message or topic is invalid.

    Attributes:
        field: the JSON path of the offending field (``sentences[1].start``), or ``None`` when the
            whole payload is at fault.
        reason: the message without decoration.
    """

    def __init__(self, reason: str, *, field: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.field = field
