"""The one error tree of :mod:`agent_bridge`.

::

    BridgeError
    ├── ConfigError        a setting is invalid (file, environment or flag); the process exits 2
    └── InputRejected      the peer sent an input we will not analyse; becomes one ErrorEvent

``InputRejected`` is the peer's fault: the shell publishes it as a :class:`schemas.ErrorEvent`
on ``eca/{agent}/error`` and carries on. A bug raises anything else and is logged with its
traceback (and, for an utterance in flight, reported as code ``internal``).
"""

from __future__ import annotations

from schemas import ERROR_CODES, ErrorEvent


class BridgeError(Exception):
    """Base of every error the bridge raises on purpose."""


class ConfigError(BridgeError):
    """A setting is invalid; ``str(exc)`` names the setting and the source it came from."""


class InputRejected(BridgeError):  # noqa: N818 - a verdict on input, reported, not a failure
    """An input from the network is rejected; publish :meth:`event` and drop the input.

    Attributes:
        code: one of :data:`schemas.ERROR_CODES`.
        agent: agent id as given (may be invalid, or ``None`` when unknown).
        utterance: utterance id as given (may be invalid, or ``None``).
        reason: human-readable reason.
    """

    def __init__(self, code: str, agent: str | None, utterance: str | None, reason: str) -> None:
        if code not in ERROR_CODES:
            raise ValueError(f"unknown error code {code!r}")  # a bug, not bad input
        super().__init__(f"{code}: {reason}")
        self.code = code
        self.agent = agent
        self.utterance = utterance
        self.reason = reason

    def event(self) -> ErrorEvent:
        """The error event to publish (ids truncated to the schema's 300-character bound)."""
        return ErrorEvent(
            self.code,
            None if self.agent is None else self.agent[:300],
            None if self.utterance is None else self.utterance[:300],
            self.reason,
        )
