"""Outputs: consumers of the frame stream, one module each (the seam is in :mod:`.base`).

To add an output: write a module here with a class that follows
:class:`~agent_bridge.outputs.base.Output` and a ``build(context) -> Output | None`` function
(``None`` when its settings leave it off), and add that function to :data:`OUTPUTS` below.
The bridge builds every registered output at start, starts them before it serves, feeds them
every tick and every sentence, and closes them at shutdown; their counters appear in
``/healthz`` under ``outputs``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from agent_bridge.config import BridgeConfig
from agent_bridge.core.rigs import RigProvider
from agent_bridge.outputs import livelink, mqtt_frames, render, viewers, vmc
from agent_bridge.outputs.base import Frame, Output, RigLike


@dataclass(frozen=True)
class OutputContext:
    """What an output may use when it is built.

    Attributes:
        config: every setting (an output reads its own).
        rigs: rig profiles and retargeting, shared by all outputs.
    """

    config: BridgeConfig
    rigs: RigProvider


#: Builds an output from the context, or ``None`` when its settings leave it off.
OutputBuilder = Callable[[OutputContext], Output | None]

#: Every output the bridge can run, in the order they get each tick.
OUTPUTS: tuple[OutputBuilder, ...] = (
    viewers.build,
    render.build,
    vmc.build,
    livelink.build,
    mqtt_frames.build,
)


def build_outputs(context: OutputContext) -> list[Output]:
    """The outputs the settings turn on."""
    built = (make(context) for make in OUTPUTS)
    return [output for output in built if output is not None]


__all__ = [
    "OUTPUTS",
    "Frame",
    "Output",
    "OutputBuilder",
    "OutputContext",
    "RigLike",
    "build_outputs",
]
