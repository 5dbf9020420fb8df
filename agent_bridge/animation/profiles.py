"""Rig profiles (tables of gains, stored as JSON) and retargeting them onto a real mesh.

A profile file is a JSON object (format ``emomorph.rig-profile``, version 1; docs/ANIMATION.md
describes every key)::

    {"format": "emomorph.rig-profile", "version": 1, "name": "arkit",
     "targets": ["browDownLeft", ...],            # every target the profile knows, in order
     "mouth_region": ["jawOpen", ...],            # where emotion is limited while talking
     "units": {"AU12": {"mouthSmileLeft": 1.0, "mouthSmileRight": 1.0}},   # optional
     "gains": {"happy": {"AU6": 0.7, "AU12": 1.0}, "mouthOpen": {"jawOpen": 1.0}},
     "aliases": {"happy": ["joy"]},               # optional other names of a target
     "sources": ["..."], "notes": {"afraid": "..."}, "description": "..."}

``gains`` maps a channel to the targets (or units, which expand into targets) it drives.
Built-in profiles ship beside this module in ``profiles/``: ``emotion``, ``arkit``, ``vrm``.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from agent_bridge.animation.channels import CHANNELS
from agent_bridge.animation.errors import ProfileError
from agent_bridge.animation.rig import Rig

#: Format tag and version of profile files.
PROFILE_FORMAT = "emomorph.rig-profile"
PROFILE_VERSION = 1
#: The profiles shipped as package data.
BUILTIN_PROFILES: tuple[str, ...] = ("emotion", "arkit", "vrm", "oculus")
#: Largest profile file read (a profile is a few kB; this guards against reading a wrong file).
MAX_PROFILE_BYTES = 1 << 20
#: Most targets a profile or a mesh may name.
MAX_TARGETS = 4096


@dataclass(frozen=True, eq=False)
class Profile:
    """A rig profile: named targets, their gains per channel and their mouth-region flags.

    Attributes:
        name: profile name (``arkit``...).
        targets: every target the profile knows, in its order.
        gains: ``len(targets) x 6`` read-only matrix, columns in ``CHANNELS`` order.
        mouth_region: per target, whether it is a mouth-region target.
        aliases: other names a mesh may use for a target (target -> names).
        description: one paragraph on what the profile is for.
        sources: citations for the mapping.
        notes: free-text remarks per channel or target (the afraid blend of ``vrm``...).
    """

    name: str
    targets: tuple[str, ...]
    gains: npt.NDArray[np.float64]
    mouth_region: tuple[bool, ...]
    aliases: Mapping[str, tuple[str, ...]] = field(default_factory=dict)
    description: str = ""
    sources: tuple[str, ...] = ()
    notes: Mapping[str, str] = field(default_factory=dict)

    def rig(self) -> Rig:
        """A rig over all of the profile's targets, in profile order."""
        return Rig(self.targets, self.gains, self.mouth_region, profile=self.name)

    @property
    def driven(self) -> tuple[str, ...]:
        """Targets with at least one nonzero gain."""
        return tuple(t for t, row in zip(self.targets, self.gains, strict=True) if row.any())

    @classmethod
    def from_json(cls, obj: Any, *, origin: str = "profile") -> Profile:
        """Build and validate a profile from parsed JSON.

        Raises:
            ProfileError: naming the key at fault.
        """
        if not isinstance(obj, dict):
            raise ProfileError(f"{origin}: a profile is a JSON object")
        if obj.get("format") != PROFILE_FORMAT:
            raise ProfileError(f"{origin}: format must be {PROFILE_FORMAT!r}")
        if obj.get("version") != PROFILE_VERSION:
            raise ProfileError(f"{origin}: version must be {PROFILE_VERSION}")
        name = obj.get("name")
        if not isinstance(name, str) or not name:
            raise ProfileError(f"{origin}: name must be a non-empty string")
        targets = _string_list(obj.get("targets"), f"{origin}: targets")
        if not targets or len(targets) > MAX_TARGETS:
            raise ProfileError(f"{origin}: targets must list 1..{MAX_TARGETS} names")
        if len(set(targets)) != len(targets):
            raise ProfileError(f"{origin}: targets has duplicate names")
        index = {t: j for j, t in enumerate(targets)}
        units_obj = obj.get("units", {})
        if not isinstance(units_obj, dict):
            raise ProfileError(f"{origin}: units must be an object")
        units: dict[str, dict[str, float]] = {}
        for unit, spread in units_obj.items():
            if unit in index:
                raise ProfileError(f"{origin}: unit {unit!r} has the name of a target")
            units[unit] = _gain_map(spread, index, f"{origin}: units.{unit}")
        gains_obj = obj.get("gains")
        if not isinstance(gains_obj, dict):
            raise ProfileError(f"{origin}: gains must be an object of channels")
        matrix = np.zeros((len(targets), len(CHANNELS)))
        for channel, drives in gains_obj.items():
            if channel not in CHANNELS:
                raise ProfileError(f"{origin}: gains.{channel}: not one of {', '.join(CHANNELS)}")
            c = CHANNELS.index(channel)
            if not isinstance(drives, dict):
                raise ProfileError(f"{origin}: gains.{channel} must be an object")
            for key, gain in drives.items():
                g = _gain(gain, f"{origin}: gains.{channel}.{key}")
                if key in units:
                    for target, share in units[key].items():
                        matrix[index[target], c] += g * share
                elif key in index:
                    matrix[index[key], c] += g
                else:
                    raise ProfileError(f"{origin}: gains.{channel}.{key}: no such target or unit")
        matrix.setflags(write=False)
        region_names = _string_list(obj.get("mouth_region", []), f"{origin}: mouth_region")
        for t in region_names:
            if t not in index:
                raise ProfileError(f"{origin}: mouth_region.{t}: no such target")
        region = tuple(t in set(region_names) for t in targets)
        aliases_obj = obj.get("aliases", {})
        if not isinstance(aliases_obj, dict):
            raise ProfileError(f"{origin}: aliases must be an object")
        aliases = {}
        for target, names in aliases_obj.items():
            if target not in index:
                raise ProfileError(f"{origin}: aliases.{target}: no such target")
            aliases[target] = tuple(_string_list(names, f"{origin}: aliases.{target}"))
        notes = obj.get("notes", {})
        if not isinstance(notes, dict) or not all(isinstance(v, str) for v in notes.values()):
            raise ProfileError(f"{origin}: notes must map names to text")
        description = obj.get("description", "")
        if not isinstance(description, str):
            raise ProfileError(f"{origin}: description must be text")
        sources = _string_list(obj.get("sources", []), f"{origin}: sources")
        return cls(
            name, tuple(targets), matrix, region, aliases, description, tuple(sources), dict(notes)
        )


def load_profile(name_or_path: str | os.PathLike[str]) -> Profile:
    """A built-in profile by name (``emotion``, ``arkit``, ``vrm``) or a profile JSON file.

    Raises:
        ProfileError: the file cannot be read, is too large, is not JSON or is malformed.
    """
    if isinstance(name_or_path, str) and name_or_path in BUILTIN_PROFILES:
        source = resources.files("agent_bridge.animation").joinpath(
            "profiles", f"{name_or_path}.json"
        )
        text = source.read_text(encoding="utf-8")
        origin = f"built-in profile {name_or_path}"
    else:
        path = Path(name_or_path)
        origin = str(path)
        try:
            if path.stat().st_size > MAX_PROFILE_BYTES:
                raise ProfileError(f"{origin}: over {MAX_PROFILE_BYTES} bytes")
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            known = ", ".join(BUILTIN_PROFILES)
            raise ProfileError(
                f"{origin}: cannot read ({exc}); built-in profiles: {known}"
            ) from None
    try:
        obj = json.loads(text)
    except ValueError as exc:
        raise ProfileError(f"{origin}: not JSON: {exc}") from None
    return Profile.from_json(obj, origin=origin)


# --------------------------------------------------------------------------------------------
# Retargeting

#: Prefixes exporters put before shape names, compared case-insensitively after any
#: ``Mesh.``-style qualifier has been cut off (Maya ``blendShape1.``, Blender ``Face.``, Unity
#: ``BS_``/``blendShape_``, CC4/Reallusion ``A``... not included: too ambiguous).
_PREFIXES = ("blendshape_", "blend_shape_", "blendshape.", "bs_", "shape_", "morph_", "mth_")
_SIDE = re.compile(
    r"^(?P<base>.+?)"
    r"(?:(?P<word>Left|Right|LEFT|RIGHT)"  # camelCase or upper-case word
    r"|[._\- ](?P<lword>left|right)"  # snake_case word
    r"|[._\- ](?P<letter>[LRlr]))$"  # _L, .R, -l ...
)


def name_key(name: str) -> tuple[str, str]:
    """The key two spellings of one target share: (folded base name, side ``""``/``L``/``R``).

    Folding: the side suffix is split off (``Left``, ``_L``, ``.L``, ``_left``...), everything up
    to the last ``.``/``:``/``|`` qualifier is dropped (``blendShape1.jawOpen``,
    ``Face.jawOpen``), exporter prefixes (``BS_``...) are dropped, then case and separators
    (``_``, ``-``, space) are ignored, so ``jaw_open``, ``JawOpen`` and ``jawOpen`` agree.
    """
    side = ""
    raw = name.strip()
    match = _SIDE.match(raw)
    if match:
        token = match.group("word") or match.group("lword") or match.group("letter") or ""
        side = token[0].upper()
        raw = match.group("base")
    for sep in (".", ":", "|"):
        if sep in raw:
            raw = raw.rsplit(sep, 1)[1] or raw
    lowered = raw.lower()
    for prefix in _PREFIXES:
        if lowered.startswith(prefix) and len(lowered) > len(prefix):
            lowered = lowered[len(prefix) :]
            break
    folded = re.sub(r"[_\-\s]", "", lowered)
    return folded, side


@dataclass(frozen=True, eq=False)
class Retarget:
    """A profile fitted to a mesh's morph targets.

    Attributes:
        rig: a rig whose targets are exactly the mesh names the profile matched, in the mesh's
            order (unmatched names are left out, so frames carry no dead weights).
        unmatched: mesh names the profile cannot drive, in the mesh's order.
        missing: profile targets with a nonzero gain that no mesh name matched.
        matches: mesh name -> the profile target(s) its row comes from (``"a+b"`` when a
            one-sided profile pair is averaged onto a mesh shape without a side).
    """

    rig: Rig
    unmatched: tuple[str, ...]
    missing: tuple[str, ...]
    matches: Mapping[str, str]


def retarget(profile: Profile | str, mesh_target_names: Sequence[str]) -> Retarget:
    """Build the rig for exactly the morph targets a mesh has.

    A mesh name matches a profile target (or one of its aliases) when their :func:`name_key`
    agree. When no exact match exists: a mesh shape without a side takes the mean of the profile's
    Left/Right pair (``mouthSmile`` <- ``mouthSmileLeft`` + ``mouthSmileRight``), and a mesh
    shape with a side takes the profile's side-less target (``browInnerUp_L`` <- ``browInnerUp``).
    Such a fallback (or an alias) is not used for a profile target the mesh also has under its
    own name, so no feature is driven twice; the fallback name is then reported as unmatched.

    Raises:
        ProfileError: ``profile`` is a name or path that does not load.
        ValueError: more than ``MAX_TARGETS`` mesh names.
    """
    prof = load_profile(profile) if isinstance(profile, str) else profile
    names = [str(n) for n in mesh_target_names]
    if len(names) > MAX_TARGETS:
        raise ValueError(f"a mesh with {len(names)} targets is over the {MAX_TARGETS} limit")
    direct: dict[tuple[str, str], int] = {}
    for j, target in enumerate(prof.targets):
        direct.setdefault(name_key(target), j)
    lookup = dict(direct)
    for target, alias_names in prof.aliases.items():
        for alias in alias_names:
            lookup.setdefault(name_key(alias), prof.targets.index(target))
    # A profile target the mesh has under its own name is driven through that name only: an alias
    # or side fallback to it as well would move the same feature twice (the default face has both
    # mouthOpen and the VRM viseme aa, an alias of mouthOpen; both at once doubles the jaw).
    named = {direct[name_key(n)] for n in names if name_key(n) in direct}
    rows: list[npt.NDArray[np.float64]] = []
    region: list[bool] = []
    matched_names: list[str] = []
    unmatched: list[str] = []
    matches: dict[str, str] = {}
    used: set[int] = set()
    for name in names:
        base, side = name_key(name)
        sources: list[int] = []
        if (base, side) in direct:
            sources = [direct[(base, side)]]
        elif (base, side) in lookup:
            sources = [lookup[(base, side)]]
        elif side == "" and (base, "L") in lookup and (base, "R") in lookup:
            sources = [lookup[(base, "L")], lookup[(base, "R")]]
        elif side and (base, "") in lookup:
            sources = [lookup[(base, "")]]
        fallback = (base, side) not in direct
        if not sources or (fallback and named.intersection(sources)):
            unmatched.append(name)
            continue
        used.update(sources)
        matched_names.append(name)
        rows.append(np.mean([prof.gains[j] for j in sources], axis=0))
        region.append(any(prof.mouth_region[j] for j in sources))
        matches[name] = "+".join(prof.targets[j] for j in sources)
    gains = np.array(rows).reshape(len(rows), len(CHANNELS))
    missing = tuple(
        t for j, t in enumerate(prof.targets) if j not in used and bool(prof.gains[j].any())
    )
    rig = Rig(matched_names, gains, region, profile=prof.name)
    return Retarget(rig, tuple(unmatched), missing, matches)


# --------------------------------------------------------------------------------------------
# Validation helpers


def _string_list(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v for v in value):
        raise ProfileError(f"{where} must be a list of non-empty strings")
    return list(value)


def _gain(value: Any, where: str) -> float:
    if (
        isinstance(value, bool)
        or not isinstance(value, int | float)
        or not math.isfinite(value)
        or abs(value) > 10.0
    ):
        raise ProfileError(f"{where}: a gain is a finite number in -10..10")
    return float(value)


def _gain_map(value: Any, index: Mapping[str, int], where: str) -> dict[str, float]:
    if not isinstance(value, dict):
        raise ProfileError(f"{where} must be an object of target gains")
    out = {}
    for target, gain in value.items():
        if target not in index:
            raise ProfileError(f"{where}.{target}: no such target")
        out[target] = _gain(gain, f"{where}.{target}")
    return out
