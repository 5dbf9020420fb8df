"""Rigs: from the channels to the weights of a mesh's morph targets.

A :class:`Rig` is a gain matrix ``G`` (one row per target, one column per channel in
:data:`~agent_bridge.animation.channels.CHANNELS` order) and a mouth-region mask. The weight of
target ``j`` is::

    limited_j = sum over the emotion channels c of G[j, c] * channel_c
    if j is a mouth-region target: limited_j = min(limited_j, channels.mouth_limit)
    w_j = clip(limited_j + sum over every other channel c of G[j, c] * channel_c, 0, 1)

which is the paper's ``M = Mn + sum_q w_q (Mt_q - Mn)`` with each emotion spread over the targets
that express it, plus the mouth-region rule of :mod:`~agent_bridge.animation.channels` (speech
owns the mouth while talking). Weights are computed in plain Python floats over precomputed
sparse columns: on arrays this small numpy's per-call overhead dominates. Targets with the same
gains (Left/Right pairs) share one sum; each channel holds the sums it adds to, and a channel at 0
is skipped (most viseme and gaze channels are 0 at any instant, and adding ``g * 0.0`` changes no
sum), so a frame costs what its nonzero channels drive. Every sum adds its terms in channel order,
as ``sum over c`` above reads, so the weights do not depend on which channels were skipped.
``bench/bench_animation.py`` measures it beside :meth:`Rig.weights_numpy`.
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

    __slots__ = (
        "_capped",
        "_free",
        "_gains",
        "_limited",
        "_mouth_region",
        "_n_sums",
        "_region_index",
        "_scatter",
        "_sum_gains",
        "_uncapped",
        "profile",
        "targets",
    )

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
        # One sum per distinct (gains row, region), so Left/Right pairs are computed once; the
        # last sum is the undriven targets' constant 0.
        rows: dict[tuple[tuple[float, ...], bool], int] = {}
        for j, row in enumerate(matrix.tolist()):
            if any(g != 0.0 for g in row):
                rows.setdefault((tuple(row), region[j]), len(rows))
        undriven = len(rows)
        self._n_sums = undriven + 1
        self._scatter = np.array(
            [rows.get((tuple(row), region[j]), undriven) for j, row in enumerate(matrix.tolist())],
            dtype=np.intp,
        )
        # Per channel, the (sum, gain) pairs it adds to: emotion (which the mouth-region limit
        # caps), then the rest (which adds on top); each in channel order.
        columns: list[list[tuple[int, float]]] = [[] for _ in CHANNELS]
        for (row, _), s in rows.items():
            for c, g in enumerate(row):
                if g != 0.0:
                    columns[c].append((s, g))
        self._limited = tuple(
            (c, tuple(col)) for c, col in enumerate(columns) if col and MOUTH_LIMITED[c]
        )
        self._free = tuple(
            (c, tuple(col)) for c, col in enumerate(columns) if col and not MOUTH_LIMITED[c]
        )
        # Mouth-region sums with an emotion part are capped at the limit; those without are 0
        # when capped, which matters only for a limit below 0 (never the engine's).
        capped: list[int] = []
        uncapped: list[int] = []
        for (row, in_mouth), s in rows.items():
            if in_mouth:
                emotional = any(g != 0.0 and MOUTH_LIMITED[c] for c, g in enumerate(row))
                (capped if emotional else uncapped).append(s)
        self._capped = tuple(capped)
        self._uncapped = tuple(uncapped)
        # The distinct rows as columns over the sums (the undriven sum's row stays 0), for
        # weights_batch: channel c adds sum_gains[c] * value_c to every sum at once.
        sum_gains = np.zeros((len(CHANNELS), self._n_sums), dtype=np.float64)
        for (row, _), s in rows.items():
            sum_gains[:, s] = row
        self._sum_gains = sum_gains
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
        sums = [0.0] * self._n_sums
        for k, column in self._limited:
            v = c[k]
            if v:  # a channel at 0 adds nothing (see the module docstring)
                for s, g in column:
                    sums[s] += g * v
        for s in self._capped:
            if sums[s] > limit:  # noqa: PLR1730 - a compare is cheaper than a call to min
                sums[s] = limit
        if limit < 0.0:
            for s in self._uncapped:
                sums[s] = limit
        for k, column in self._free:
            v = c[k]
            if v:
                for s, g in column:
                    sums[s] += g * v
        clipped = [1.0 if v > 1.0 else (v if v > 0.0 else 0.0) for v in sums]
        return np.array(clipped, dtype=np.float64).take(self._scatter)

    def weights_batch(
        self, values: npt.NDArray[np.float64], limits: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """:meth:`weights` of many frames at once, bit for bit: row ``i`` is the weights of
        ``Channels(values[i], mouth_limit=limits[i])``.

        The same sums in the same channel order, one numpy operation per driven channel over
        every frame: a channel at 0, or a gain of 0, adds a signed zero, which changes no sum
        (a sum is never -0.0), so the frames' skipped terms are no different from
        :meth:`weights`' skipped ones.

        Args:
            values: ``frames x len(CHANNELS)`` channel values (:attr:`Channels.values` rows).
            limits: per frame, :attr:`Channels.mouth_limit`.

        Returns:
            ``frames x len(targets)`` float64, each in [0, 1].
        """
        n = values.shape[0]
        sums = np.zeros((n, self._n_sums), dtype=np.float64)
        gains = self._sum_gains
        for k, _ in self._limited:
            sums += values[:, k, None] * gains[k]
        if self._capped:
            capped = list(self._capped)
            sums[:, capped] = np.where(
                sums[:, capped] > limits[:, None], limits[:, None], sums[:, capped]
            )
        if self._uncapped:
            below = limits < 0.0
            if below.any():
                for s in self._uncapped:
                    sums[below, s] = limits[below]
        for k, _ in self._free:
            sums += values[:, k, None] * gains[k]
        # As weights(): above 1 -> 1, above 0 -> itself, else (0, -0.0, NaN) -> 0.
        clipped = np.where(sums > 1.0, 1.0, np.where(sums > 0.0, sums, 0.0))
        return clipped.take(self._scatter, axis=1)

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
