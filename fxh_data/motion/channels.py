"""Named, ordered channel sets, and matching a source's channel names to one by name.

Channel order differs between tools for the same names (Live Link Face's CSV, Apple's
documentation, MediaPipe-based models; UniTalker #5/#23): channels are matched by name, never by
position (docs/facts.md §10).
"""

from __future__ import annotations

from dataclasses import dataclass

from fxh_data.errors import InputError

# Apple's ARFaceAnchor.BlendShapeLocation, in Live Link Face's CSV order (docs/facts.md §10).
ARKIT52: tuple[str, ...] = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft", "EyeSquintLeft",
    "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight", "EyeLookOutRight", "EyeLookUpRight",
    "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight", "JawLeft", "JawOpen", "MouthClose",
    "MouthFunnel", "MouthPucker", "MouthRight", "MouthLeft", "MouthSmileLeft", "MouthSmileRight",
    "MouthFrownLeft", "MouthFrownRight", "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft",
    "MouthStretchRight", "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper",
    "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft",
    "MouthUpperUpRight", "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight",
    "CheekPuff", "CheekSquintLeft", "CheekSquintRight", "NoseSneerLeft", "NoseSneerRight", "TongueOut",
)
# What Live Link Face records after the 52 shapes: head and eye rotations (radians, not weights).
LIVE_LINK_ROTATIONS: tuple[str, ...] = (
    "HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch", "LeftEyeRoll",
    "RightEyeYaw", "RightEyePitch", "RightEyeRoll",
)
WEIGHT_RANGE = (0.0, 1.0)  # an ARKit weight's documented range
CUSTOM = "custom"  # the name of a channel set given by its names only


@dataclass(frozen=True)
class ChannelSet:
    """A named, ordered set of channels: ``name`` ('arkit52', or CUSTOM for a set given by its
    names) and its ``names`` in the set's canonical order."""

    name: str
    names: tuple[str, ...]


KNOWN_SETS: dict[str, ChannelSet] = {"arkit52": ChannelSet("arkit52", ARKIT52)}


def _key(name: str) -> str:
    """Names compare without case (Apple writes ``jawOpen``, Live Link Face ``JawOpen``)."""
    return name.strip().casefold()


def channel_set_of(names: tuple[str, ...] | list[str]) -> ChannelSet:
    """The known set whose names these are in some order (case aside), else a CUSTOM set of them."""
    keys = {_key(n) for n in names}
    for known in KNOWN_SETS.values():
        if len(names) == len(known.names) and keys == {_key(n) for n in known.names}:
            return known
    return ChannelSet(CUSTOM, tuple(names))


def order_into(names: list[str] | tuple[str, ...], target: ChannelSet, source: str) -> list[int]:
    """The column of ``names`` (a source's channel names, in its order) that holds each channel of
    ``target``, in ``target``'s order: ``array[:, order_into(...)]`` reorders a source's (T, C)
    array into the set's order. InputError naming ``source`` and the channel for a name not in the
    set, a name given twice, or a channel of the set the source lacks."""
    wanted = {_key(n): i for i, n in enumerate(target.names)}
    seen: dict[str, int] = {}
    for column, name in enumerate(names):
        k = _key(name)
        if k not in wanted:
            raise InputError(source, f"channel {name!r} is not in the {target.name} set", "unreadable")
        if k in seen:
            raise InputError(source, f"channel {name!r} is given twice (columns {seen[k] + 1} and {column + 1})",
                             "unreadable")
        seen[k] = column
    missing = [n for n in target.names if _key(n) not in seen]
    if missing:
        more = f" and {len(missing) - 1} more" if len(missing) > 1 else ""
        raise InputError(source, f"channel {missing[0]!r}{more} of the {target.name} set is missing", "unreadable")
    return [seen[_key(n)] for n in target.names]


def names_in(names: list[str] | tuple[str, ...], candidates: tuple[str, ...]) -> tuple[str, ...]:
    """The names of ``candidates`` that ``names`` holds (case aside, as ``order_into`` compares
    them), in ``candidates``' order and spelling."""
    keys = {_key(n) for n in names}
    return tuple(c for c in candidates if _key(c) in keys)


def order_difference(names: tuple[str, ...], target: ChannelSet) -> list[tuple[str, int, int]]:
    """Where ``names`` (the same channels) stand apart from ``target``'s order: (name, its position
    in ``names``, its canonical position), 0-based, for each channel out of place."""
    canonical = {_key(n): i for i, n in enumerate(target.names)}
    return [(n, i, canonical[_key(n)]) for i, n in enumerate(names)
            if _key(n) in canonical and canonical[_key(n)] != i]
