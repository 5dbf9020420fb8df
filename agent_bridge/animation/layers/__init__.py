"""The layers of the face, one module each; the engine samples them in this order.

To add a layer: write a module here whose class follows :class:`~.base.Layer` (its channels
declared in :mod:`schemas.channels`), and add its class to :data:`DEFAULT_LAYERS` below, where
its place is its precedence (a layer may read the channels of those before it). A layer with
settings of its own (a frozen dataclass whose ``__post_init__`` raises
:class:`~agent_bridge.animation.errors.ConfigError` naming ``animation.NAME.KEY``) adds it to
:data:`LAYER_SETTINGS`: the bridge's ``[animation.NAME]`` section (and its per-agent
``[animation.agents.AGENT.NAME]``) is derived from it.
"""

from collections.abc import Mapping
from types import MappingProxyType

from agent_bridge.animation.layers.base import FaceDraft, Layer, Timeline, Utterance
from agent_bridge.animation.layers.emotion import EmotionLayer
from agent_bridge.animation.layers.eyes import EyesLayer, EyesSettings
from agent_bridge.animation.layers.head import HeadLayer, HeadSettings
from agent_bridge.animation.layers.mouth import MouthLayer
from agent_bridge.animation.layers.visemes import VisemeLayer

#: The layers of what is said: the paper's face (emotion as morph weights, a talking mouth).
SPEECH_LAYERS = (EmotionLayer, MouthLayer)
#: The layers every engine has unless given others, in precedence order: what is said (the
#: lips' shapes after the jaw's loudness), then the living face (eyes read the emotion
#: channels; the head reads them too).
DEFAULT_LAYERS = (*SPEECH_LAYERS, VisemeLayer, EyesLayer, HeadLayer)
#: Each configurable layer's settings type, by layer name: ``[animation.NAME]`` in the bridge's
#: settings, and what ``Engine(settings={NAME: ...})`` hands that layer.
LAYER_SETTINGS: Mapping[str, type[object]] = MappingProxyType(
    {EyesLayer.name: EyesSettings, HeadLayer.name: HeadSettings}
)

__all__ = [
    "DEFAULT_LAYERS",
    "LAYER_SETTINGS",
    "SPEECH_LAYERS",
    "EmotionLayer",
    "EyesLayer",
    "EyesSettings",
    "FaceDraft",
    "HeadLayer",
    "HeadSettings",
    "Layer",
    "MouthLayer",
    "Timeline",
    "Utterance",
    "VisemeLayer",
]
