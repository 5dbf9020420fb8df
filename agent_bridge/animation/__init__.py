"""The pure animation engine: analyses in, weight frames out. No asyncio, no clock, no I/O.

- :class:`Engine` / :class:`EngineConfig`: ``feed(analysis, start)``, ``channels_at(t)``,
  ``frame_at(t, rig)``; a stream piece by piece with ``begin``, ``extend``, ``finish``; the
  theory of operation is at the top of :mod:`.engine`.
- :class:`Channels` / :data:`CHANNELS`: the face's six abstract channels.
- :class:`Rig`, :class:`Profile`, :func:`load_profile`, :func:`retarget`: from channels to the
  weights of a particular mesh's morph targets; built-in profiles ``emotion``, ``arkit``, ``vrm``.
- :func:`agent_bridge.animation.plot.plot_utterance` (needs matplotlib) draws one utterance.
"""

from agent_bridge.animation.channels import CHANNELS, NEUTRAL_CHANNELS, Channels
from agent_bridge.animation.engine import Engine, EngineConfig, LayerFactory, agent_seed
from agent_bridge.animation.errors import AnimationError, ConfigError, ProfileError
from agent_bridge.animation.profiles import (
    BUILTIN_PROFILES,
    Profile,
    Retarget,
    load_profile,
    name_key,
    retarget,
)
from agent_bridge.animation.rig import Rig

__all__ = [
    "BUILTIN_PROFILES",
    "CHANNELS",
    "NEUTRAL_CHANNELS",
    "AnimationError",
    "Channels",
    "ConfigError",
    "Engine",
    "EngineConfig",
    "LayerFactory",
    "Profile",
    "ProfileError",
    "Retarget",
    "Rig",
    "agent_seed",
    "load_profile",
    "name_key",
    "retarget",
]
