"""World and robot state carried by a search node.

Both are immutable values: an action returns new states and never touches its parent's, so sibling
branches cannot see each other's effects (the authors' ``placed_object`` counters were one dict shared
by every node, and slot counts leaked across branches). Arrays inside are read-only.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Mapping

import numpy as np
import torch

from sydebo.scenes import Scene
from sydebo.spatial import yaw_pose

from .geometry import table_slots, translated


def _frozen(array) -> np.ndarray:
    array = np.array(array, dtype=float)
    array.flags.writeable = False
    return array


@dataclasses.dataclass(frozen=True)
class BoxPlacement:
    """Where a box is: its world ``pose`` (4x4, centre) at ``time``, moving with ``velocity`` (world m/s,
    non-zero on a running belt). ``where``: the supporting table or belt, a bin, or ``"gripper"``;
    ``slot``: the table slot it occupies, if placed on one."""

    pose: np.ndarray
    where: str
    time: float = 0.0
    velocity: np.ndarray = dataclasses.field(default_factory=lambda: _frozen(np.zeros(3)))
    slot: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "pose", _frozen(self.pose))
        object.__setattr__(self, "velocity", _frozen(self.velocity))

    def pose_at(self, time: float) -> np.ndarray:
        """Constant-velocity prediction: the pose translated by velocity · (time - self.time)."""
        if not self.velocity.any():
            return self.pose
        return translated(self.pose, self.velocity * (time - self.time))

    @property
    def moving(self) -> bool:
        return bool(self.velocity.any())


@dataclasses.dataclass(frozen=True)
class HeldBox:
    """The box in the gripper: ``grasp`` is its pose in the TCP frame (box = TCP ∘ grasp), ``mode`` the
    grasp ("top"/"side"), ``destination`` the (table, slot) reserved for it by a move-to-table."""

    name: str
    grasp: np.ndarray
    mode: str
    destination: tuple[str, int] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "grasp", _frozen(self.grasp))


@dataclasses.dataclass(frozen=True)
class WorldState:
    """Every box's placement, the held box, and the table slots in use (table name -> slot indices)."""

    boxes: Mapping[str, BoxPlacement]
    held: HeldBox | None = None
    occupied_slots: Mapping[str, frozenset[int]] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "boxes", types.MappingProxyType(dict(self.boxes)))
        object.__setattr__(self, "occupied_slots", types.MappingProxyType(dict(self.occupied_slots)))

    @staticmethod
    def from_scene(scene: Scene, slot_pitch: float | None = None, slot_edge_margin: float = 0.0,
                   slot_reach: tuple[float, float] = (0.0, float("inf"))) -> "WorldState":
        """The scene at time 0: boxes on their supports (belt boxes moving with the belt). With a slot
        layout given, slots of every table already covered by a box (within half a pitch) are occupied."""
        boxes, occupied = {}, {}
        for box in scene.boxes:
            support = scene.support_of(box)
            velocity = scene.belt.velocity if support is scene.belt else (0.0, 0.0, 0.0)
            boxes[box.name] = BoxPlacement(yaw_pose(box.position, box.yaw), support.name, 0.0, velocity)
        if slot_pitch is not None:
            for table in scene.tables:
                slots = table_slots(scene, table, slot_pitch, slot_edge_margin, slot_reach)
                covered = {
                    int(i) for name, placement in boxes.items() if placement.where == table.name
                    for i in np.flatnonzero(np.linalg.norm(slots - placement.pose[:2, 3], axis=1) < slot_pitch / 2)
                }
                if covered:
                    occupied[table.name] = frozenset(covered)
        return WorldState(boxes, None, occupied)

    def box_pose(self, name: str, time: float) -> np.ndarray:
        """World pose of a box's centre at ``time`` (belt boxes predicted at constant velocity)."""
        try:
            return self.boxes[name].pose_at(time)
        except KeyError:
            raise KeyError(f"world has no box {name!r}; boxes: {sorted(self.boxes)}") from None

    def free_slots(self, table: str, n_slots: int) -> list[int]:
        used = self.occupied_slots.get(table, frozenset())
        return [i for i in range(n_slots) if i not in used]

    # -- copy-on-write updates ------------------------------------------------------------------
    def with_box(self, name: str, placement: BoxPlacement) -> "WorldState":
        return dataclasses.replace(self, boxes={**self.boxes, name: placement})

    def with_held(self, held: HeldBox | None) -> "WorldState":
        return dataclasses.replace(self, held=held)

    def with_slot(self, table: str, slot: int) -> "WorldState":
        used = self.occupied_slots.get(table, frozenset())
        if slot in used:
            raise ValueError(f"slot {slot} of {table} is already occupied")
        return dataclasses.replace(self, occupied_slots={**self.occupied_slots, table: used | {slot}})


@dataclasses.dataclass(frozen=True)
class RobotState:
    """Joint state at ``time`` (s since the plan's start), the commanded finger opening, and whether the
    gripper is at a contact (at an object it grasped, placed or pushed: the next motion lifts first)."""

    q: torch.Tensor
    qd: torch.Tensor
    time: float = 0.0
    gripper_width: float = 0.0
    at_contact: bool = False

    @staticmethod
    def at_rest(q: torch.Tensor, gripper_width: float, time: float = 0.0) -> "RobotState":
        return RobotState(q.clone(), torch.zeros_like(q), time, gripper_width, False)
