"""Rigs by profile and retargeted to a mesh's target names, cached (retargeting is per mesh,
not per frame). Shared by every output that drives a mesh."""

from __future__ import annotations

from agent_bridge.animation import Profile, Retarget, Rig, load_profile, retarget
from agent_bridge.core.buffers import BoundedMap

#: Retargeted rigs kept (one per distinct mesh seen recently).
RETARGETS_KEPT = 64


class RigProvider:
    """Profile rigs and retargeted rigs, built once and shared."""

    def __init__(self) -> None:
        self._profiles: dict[str, Profile] = {}
        self._rigs: dict[str, Rig] = {}
        self._retargeted: BoundedMap[tuple[str, tuple[str, ...]], Retarget] = BoundedMap(
            RETARGETS_KEPT
        )

    def profile(self, name: str) -> Profile:
        """The profile called ``name`` (built-in or a file path)."""
        prof = self._profiles.get(name)
        if prof is None:
            prof = load_profile(name)
            self._profiles[name] = prof
        return prof

    def rig(self, name: str) -> Rig:
        """A rig over all of a profile's targets."""
        rig = self._rigs.get(name)
        if rig is None:
            rig = self.profile(name).rig()
            self._rigs[name] = rig
        return rig

    def retarget(self, name: str, targets: tuple[str, ...]) -> Retarget:
        """The profile retargeted to a mesh's names: ``.rig``, ``.unmatched``, ``.missing``."""
        key = (name, targets)
        result = self._retargeted.get(key)
        if result is None:
            result = retarget(self.profile(name), list(targets))
            self._retargeted.put(key, result)
        return result
