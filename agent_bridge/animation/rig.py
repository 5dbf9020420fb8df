"""Rigs: from the channels to the weights of a mesh's morph targets.

A :class:`Rig` is a gain matrix ``G`` (one row per target, one column per channel in
:data:`~agent_bridge.animation.channels.CHANNELS` order) and a mouth-region mask. The weight of
target ``j`` is::

    limited_j = sum over the emotion channels c of G[j, c] * channel_c
    if j is a mouth-region target: limited_j = min(limited_j, channels.mouth_limit)
    w_j = clip(limited_j + sum over every other channel c of G[j, c] * channel_c, 0, 1)

which is the paper's ``M = Mn + sum_q w_q (Mt_q - Mn)`` with each emotion spread over the targets
that express it, plus the mouth-region rule of :mod:`~agent_bridge.animation.channels` (speech
owns the mouth while talking). Weights are computed in plain Python floats over a precomputed
sparse table: on arrays this small numpy's per-call overhead dominates, so the float loop is as
fast as numpy for the 52 ARKit targets and two to three times faster for the 6- and 18-target
rigs (``bench/bench_animation.py`` measures both).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from agent_bridge.animation.channels import CHANNELS, MOUTH_LIMITED, Channels

_LIMITED = np.array(MOUTH_LIMITED, dtype=bool)


class Rig:
    """Maps :class:`Channels` to weights for an ordered list of morph targets.

    Args:
        targets: target names, in the order weights are produced.
        gains: ``len(targets) x len(CHANNELS)`` matrix, columns in ``CHANNELS`` order.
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
        # Left/Right pairs are computed once: (limited terms, free terms, mouth region, indices).
        groups: dict[tuple[tuple[float, ...], bool], list[int]] = {}
        for j, row in enumerate(matrix.tolist()):
            if any(g != 0.0 for g in row):
                groups.setdefault((tuple(row), region[j]), []).append(j)
        self._table = tuple(
            (
                tuple((c, g) for c, g in enumerate(row) if g != 0.0 and MOUTH_LIMITED[c]),
                tuple((c, g) for c, g in enumerate(row) if g != 0.0 and not MOUTH_LIMITED[c]),
                in_mouth,
                tuple(indices),
            )
            for (row, in_mouth), indices in groups.items()
        )
        self._region_index = np.flatnonzero(np.asarray(region, dtype=bool))

    @property
    def gains(self) -> npt.NDArray[np.float64]:
        """The gain matrix (read-only), ``len(targets) x len(CHANNELS)``."""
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
        c = channels.values
        limit = channels.mouth_limit
        out = [0.0] * len(self.targets)
        for limited, free, in_mouth, indices in self._table:
            value = 0.0
            for k, g in limited:
                value += g * c[k]
            if in_mouth and value > limit:
                value = limit
            for k, g in free:
                value += g * c[k]
            value = 1.0 if value > 1.0 else (value if value > 0.0 else 0.0)
            for j in indices:
                out[j] = value
        return np.array(out, dtype=np.float64)

    def weights_numpy(self, channels: Channels) -> npt.NDArray[np.float64]:
        """The same weights computed with numpy matrix products (the benchmark's comparison)."""
        values = channels.as_array()
        limited = self._gains[:, _LIMITED] @ values[_LIMITED]
        if channels.mouth_limit < 1.0:
            region = self._region_index
            limited[region] = np.minimum(limited[region], channels.mouth_limit)
        limited += self._gains[:, ~_LIMITED] @ values[~_LIMITED]
        clipped: npt.NDArray[np.float64] = np.clip(limited, 0.0, 1.0)
        return clipped
