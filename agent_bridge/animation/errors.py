"""Errors of the animation package.

Exception tree::

    AnimationError                 base of everything this package raises on purpose
    ├── ConfigError(ValueError)    an EngineConfig value out of range (a caller's mistake)
    └── ProfileError(ValueError)   a rig profile file that is malformed or names unknown targets

Misuse of the engine API (feeding something that is not an Analysis, asking ``start_of`` an
unknown id) raises the standard ``TypeError``/``KeyError``: bugs in the caller, not bad data.
"""

from __future__ import annotations


class AnimationError(Exception):
    """Base class of the animation package's own errors."""


class ConfigError(AnimationError, ValueError):
    """An :class:`~agent_bridge.animation.engine.EngineConfig` field is out of range."""


class ProfileError(AnimationError, ValueError):
    """A rig profile is malformed: wrong structure, unknown channel or target, bad gain."""
