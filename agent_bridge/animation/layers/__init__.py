"""The layers of the face, one module each; the engine samples them in this order.

To add a layer: write a module here whose class follows :class:`~.base.Layer` (its channels
declared in :mod:`schemas.channels`), and add its class to :data:`DEFAULT_LAYERS` below, where
its place is its precedence (a layer may read the channels of those before it).
"""

from agent_bridge.animation.layers.base import FaceDraft, Layer, Timeline, Utterance
from agent_bridge.animation.layers.emotion import EmotionLayer
from agent_bridge.animation.layers.eyes import EyesLayer, EyesSettings
from agent_bridge.animation.layers.head import HeadLayer, HeadSettings
from agent_bridge.animation.layers.mouth import MouthLayer

#: The layers of what is said: the paper's face (emotion as morph weights, a talking mouth).
SPEECH_LAYERS = (EmotionLayer, MouthLayer)
#: The layers every engine has unless given others, in precedence order: what is said, then
#: the living face (eyes read the emotion channels; the head reads them too).
DEFAULT_LAYERS = (*SPEECH_LAYERS, EyesLayer, HeadLayer)

__all__ = [
    "DEFAULT_LAYERS",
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
]
