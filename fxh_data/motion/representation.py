"""What a sample's per-frame numbers are: its ``Representation``, recorded in the manifest.

Three kinds (``KINDS``):

- ``vertices``: (T, V, 3) positions of a fixed topology (``topology``: its name, ``vertices``: V);
  the shard member is ``vertices.npy`` (or float16 ``offsets.npy``), as before schema 4.
- ``weights``: (T, C) float32 weights of a named, ordered channel set (``channel_set``: 'arkit52'
  or 'custom'; ``channels``: the C names in the dataset's order; ``range``: the declared
  [low, high] of every weight, None for unbounded); the shard member is ``motion.npy``.
- ``parameters``: (T, C) float32 parameters of a named parametric model (``model``: 'flame',
  ``version``: '2020' or '2023', ``exp``: expression coefficients, ``pose_joints``: the joints
  whose axis-angle (3 numbers each, radians) are kept, ``shape``: shape coefficients per subject,
  kept in templates.npz, not per frame); ``channels`` names every column:
  ``exp_000``…, then ``<joint>_rx/_ry/_rz`` per kept joint; the shard member is ``motion.npy``.

Datasets of schema ≤ 3 have no representation field: they are ``vertices`` of their manifest's
vertex count (``Representation.vertices_of``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from fxh_data.dataset.codec import CHOICES, OMITTED, Record
from fxh_data.errors import DatasetError

VERTICES, WEIGHTS, PARAMETERS = "vertices", "weights", "parameters"
KINDS = (VERTICES, WEIGHTS, PARAMETERS)
MOTION = "motion.npy"  # the shard member of a (T, C) float32 motion of weights or parameters
UNNAMED_TOPOLOGY = "unnamed"  # the topology of a vertex dataset that names none (every dataset before schema 4)

FLAME = "flame"
FLAME_VERSIONS = ("2020", "2023")
FLAME_JOINTS = ("global", "neck", "jaw", "eye_left", "eye_right")  # FLAME's kintree order, 3 numbers each
FLAME_KEPT_DEFAULT = ("global", "jaw")  # the 6 pose numbers most datasets keep (ARTalk, EMOTE, DiffPoseTalk)
FLAME_MAX_EXP, FLAME_MAX_SHAPE = 100, 300  # shapedirs holds 300 shape then 100 expression directions
AXES = ("rx", "ry", "rz")


def flame_channels(exp: int, pose_joints: tuple[str, ...]) -> tuple[str, ...]:
    """The column names of a FLAME parameter motion: ``exp_000``… then each kept joint's axis-angle."""
    return tuple(f"exp_{i:03d}" for i in range(exp)) + tuple(f"{j}_{a}" for j in pose_joints for a in AXES)


@dataclass(frozen=True, kw_only=True)
class Representation(Record, what="representation"):
    """A dataset's motion representation (module docstring): the ``kind`` and the fields of that kind."""

    kind: str = field(metadata={CHOICES: KINDS})
    # vertices
    topology: str | None = field(default=None, metadata={OMITTED: True})
    vertices: int | None = field(default=None, metadata={OMITTED: True})
    # weights and parameters
    channels: tuple[str, ...] | None = field(default=None, metadata={OMITTED: True})
    # weights
    channel_set: str | None = field(default=None, metadata={OMITTED: True})
    range: tuple[float, float] | None = field(default=None, metadata={OMITTED: True})
    # parameters
    model: str | None = field(default=None, metadata={OMITTED: True, CHOICES: (FLAME,)})
    version: str | None = field(default=None, metadata={OMITTED: True, CHOICES: FLAME_VERSIONS})
    exp: int | None = field(default=None, metadata={OMITTED: True})
    pose_joints: tuple[str, ...] | None = field(default=None, metadata={OMITTED: True})
    shape: int | None = field(default=None, metadata={OMITTED: True})

    _OF_KIND = {VERTICES: ("topology", "vertices"), WEIGHTS: ("channels", "channel_set"),
                PARAMETERS: ("channels", "model", "version", "exp", "pose_joints", "shape")}

    def check(self, what: str) -> None:
        own = self._OF_KIND[self.kind]
        for name in own:
            if getattr(self, name) is None:
                raise DatasetError(f"{what}: a {self.kind} representation needs field {name!r}")
        for name in {n for names in self._OF_KIND.values() for n in names} | {"range"}:
            if name not in own and name != "range" and getattr(self, name) is not None:
                raise DatasetError(f"{what}: field {name!r} does not belong to a {self.kind} representation")
        if self.range is not None and (self.kind != WEIGHTS or not self.range[0] < self.range[1]):
            raise DatasetError(f"{what}: field 'range' {list(self.range)} is no [low, high] of weights")
        if self.channels is not None and len(set(self.channels)) != len(self.channels):
            raise DatasetError(f"{what}: a channel name is given twice")
        if self.kind == PARAMETERS:
            unknown = [j for j in self.pose_joints if j not in FLAME_JOINTS]
            if unknown or not 0 <= self.exp <= FLAME_MAX_EXP or not 0 <= self.shape <= FLAME_MAX_SHAPE:
                raise DatasetError(f"{what}: FLAME exp {self.exp}, shape {self.shape}, pose joints "
                                   f"{list(self.pose_joints)}: expected exp ≤ {FLAME_MAX_EXP}, "
                                   f"shape ≤ {FLAME_MAX_SHAPE}, joints of {', '.join(FLAME_JOINTS)}")
            if self.channels != flame_channels(self.exp, self.pose_joints):
                raise DatasetError(f"{what}: the channels are not those of FLAME exp {self.exp} and pose "
                                   f"joints {', '.join(self.pose_joints)}")

    @property
    def width(self) -> int:
        """Numbers per frame: 3V for vertices, C for weights and parameters."""
        return 3 * self.vertices if self.kind == VERTICES else len(self.channels)

    @property
    def is_vertices(self) -> bool:
        return self.kind == VERTICES

    @classmethod
    def vertices_of(cls, count: int, topology: str = UNNAMED_TOPOLOGY) -> Representation:
        return cls(kind=VERTICES, topology=topology, vertices=count)

    @classmethod
    def weights_of(cls, channels: tuple[str, ...], channel_set: str,
                   range: tuple[float, float] | None) -> Representation:  # noqa: A002 (the field's name)
        return cls(kind=WEIGHTS, channels=tuple(channels), channel_set=channel_set, range=range)

    @classmethod
    def flame(cls, version: str, exp: int, pose_joints: tuple[str, ...] = FLAME_KEPT_DEFAULT,
              shape: int = 0) -> Representation:
        return cls(kind=PARAMETERS, channels=flame_channels(exp, pose_joints), model=FLAME, version=version,
                   exp=exp, pose_joints=tuple(pose_joints), shape=shape)

    def describe(self) -> str:
        """One line: 'vertices: 23370 of topology biwi', 'weights: 52 channels of arkit52 in [0, 1]',
        'parameters: FLAME 2023, exp 100, pose global+jaw (106 numbers), shape 0'."""
        if self.kind == VERTICES:
            return f"vertices: {self.vertices} of topology {self.topology}"
        if self.kind == WEIGHTS:
            bound = "" if self.range is None else f" in [{self.range[0]:g}, {self.range[1]:g}]"
            return f"weights: {len(self.channels)} channels of {self.channel_set}{bound}"
        return (f"parameters: FLAME {self.version}, exp {self.exp}, pose {'+'.join(self.pose_joints) or 'none'} "
                f"({self.width} numbers), shape {self.shape}")
