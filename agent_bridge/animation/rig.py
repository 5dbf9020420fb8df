"""Rigs: from the six channels to the weights of a mesh's morph targets.

A :class:`Rig` is a gain matrix ``G`` (one row per target, one column per channel in
:data:`~agent_bridge.animation.channels.CHANNELS` order) and a mouth-region mask. The weight of
target ``j`` is::

    emotion_j = sum over the five emotions e of G[j, e] * channel_e
    if j is a mouth-region target: emotion_j = min(emotion_j, channels.mouth_limit)
    w_j = clip(emotion_j + G[j, mouthOpen] * channels.mouthOpen, 0, 1)

which is the paper's ``M = Mn + sum_q w_q (Mt_q - Mn)`` with each emotion spread over the targets
that express it, plus the rule that speech owns the mouth while talking. Weights are computed in
plain Python floats over a precomputed sparse table: on arrays this small numpy's per-call
overhead dominates, so the float loop is as fast as numpy for the 52 ARKit targets and two to
three times faster for the 6- and 18-target rigs (``bench/bench_animation.py`` measures both).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from agent_bridge.animation.channels import CHANNELS, N_EMOTIONS, Channels

_MOUTH = N_EMOTIONS


class Rig:
    """Maps :class:`Channels` to weights for an ordered list of morph targets.

    Args:
        targets: target names, in the order weights are produced.
        gains: ``len(targets) x 6`` matrix, columns in ``CHANNELS`` order.
        mouth_region: per target, whether it belongs to the mouth region (lips, jaw, cheeks),
            where emotion is limited while talking. Defaults to no target.
        profile: name of the profile this rig was built from, for messages.

    Raises:
        ValueError: shapes disagree or a gain is not finite.
    """

    __slots__ = ("_gains", "_mouth_region", "_region_index", "_table", "profile", "targets")

    def __init__(
        self,
        targets: Sequence[str],
        gains: npt.ArrayLike,
        mouth_region: Sequence[bool] | None = None,
        *,
        profile: str = "",
    ) -> None:
        self.targets: tuple[str, ...] = tuple(targets)
        matrix = np.array(gains, dtype=np.float64)
        if matrix.size == 0 and not self.targets:
            matrix = matrix.reshape(0, len(CHANNELS))
        if matrix.shape != (len(self.targets), len(CHANNELS)):
            raise ValueError(
                f"rig gains must be {len(self.targets)} x {len(CHANNELS)}, got {matrix.shape}"
            )
        if not np.all(np.isfinite(matrix)):
            raise ValueError("rig gains must be finite")
        matrix.setflags(write=False)
        self._gains = matrix
        region = (
            tuple(bool(m) for m in mouth_region)
            if mouth_region is not None
            else (False,) * len(self.targets)
        )
        if len(region) != len(self.targets):
            raise ValueError("mouth_region needs one flag per target")
        self._mouth_region = region
        self.profile = profile
        # Sparse table of the driven targets, one entry per distinct (row, region) so that
        # Left/Right pairs are computed once: (emotion terms, mouth gain, mouth region, indices).
        groups: dict[tuple[tuple[float, ...], bool], list[int]] = {}
        for j, row in enumerate(matrix.tolist()):
            if any(g != 0.0 for g in row):
                groups.setdefault((tuple(row), region[j]), []).append(j)
        self._table = tuple(
            (
                tuple((e, g) for e, g in enumerate(row[:N_EMOTIONS]) if g != 0.0),
                row[_MOUTH],
                in_mouth,
                tuple(indices),
            )
            for (row, in_mouth), indices in groups.items()
        )
        self._region_index = np.flatnonzero(np.asarray(region, dtype=bool))

    @property
    def gains(self) -> npt.NDArray[np.float64]:
        """The gain matrix (read-only), ``len(targets) x 6``."""
        return self._gains

    @property
    def mouth_region(self) -> tuple[bool, ...]:
        """Per target, whether emotion is limited there while talking."""
        return self._mouth_region

    def __len__(self) -> int:
        return len(self.targets)

    def __repr__(self) -> str:
        return f"Rig(profile={self.profile!r}, targets={len(self.targets)})"

    def weights(self, channels: Channels) -> npt.NDArray[np.float64]:
        """Weights for ``channels`` in :attr:`targets` order: float64, each in [0, 1]."""
        c = (channels.happy, channels.sad, channels.angry, channels.afraid, channels.surprised)
        mouth = channels.mouthOpen
        limit = channels.mouth_limit
        out = [0.0] * len(self.targets)
        for terms, mouth_gain, in_mouth, indices in self._table:
            value = 0.0
            for e, g in terms:
                value += g * c[e]
            if in_mouth and value > limit:
                value = limit
            value += mouth_gain * mouth
            value = 1.0 if value > 1.0 else (value if value > 0.0 else 0.0)
            for j in indices:
                out[j] = value
        return np.array(out, dtype=np.float64)

    def weights_numpy(self, channels: Channels) -> npt.NDArray[np.float64]:
        """The same weights computed with numpy matrix products (the benchmark's comparison)."""
        values = channels.as_array()
        emotion = self._gains[:, :N_EMOTIONS] @ values[:N_EMOTIONS]
        if channels.mouth_limit < 1.0:
            region = self._region_index
            emotion[region] = np.minimum(emotion[region], channels.mouth_limit)
        emotion += self._gains[:, _MOUTH] * values[_MOUTH]
        return np.clip(emotion, 0.0, 1.0)
