"""Which boxes obstruct which: ``(unobstructed a b)`` facts computed from scene geometry.

The rule. Box b **obstructs** box a when b's solid intersects one of the volumes the gripper sweeps to
reach a (its *approach volumes*). A box can be taken away in the search only when nothing is in any of
its approach volumes, because the symbolic layer leaves the choice between a top and a side grasp to the
trajectory layer and both must stay possible (as in the authors' domains, where both approach actions
need every ``unobstructed`` fact).

Approach volumes of a box a resting on a support surface, in that support's frame:

* **top** (graspable boxes): the open fingers descending around a. A rectangle centred on a and turned
  with it, ``open_width + 2 * finger_thickness`` long along a's own y axis (the fingers close across it)
  and ``finger_depth`` wide, from the support's top face up.
* **side** (graspable boxes): the open gripper travelling horizontally along the robot's forward axis,
  from ``side_standoff`` behind a's centre (the pre-grasp pose) to a's far face; as wide as the open
  fingers (``open_width + 2 * finger_thickness``), from the support's top face to a's top.
* **push** (boxes too large for the open gripper, which are pushed instead): the side corridor, made at
  least as wide as the box, since the pushing gripper must meet its whole face.

On a moving belt the gripper keeps its world position while the belt carries every box, so in the belt
frame (where the boxes stand still) it sweeps *downstream* of a: each volume is extended downstream by
the belt travel during the approach, ``|v| * approach_duration``. Only boxes on the same support are
compared (they share that frame; different tables are apart).

The defaults are the WSG-50 and the authors' approach set-up; on the paper's scenes they give
box_0 <- box_1, box_2; box_1 <- box_3; box_2 <- box_3; box_5 <- box_4 in clutter (the authors' hand-
written list, less box_2 <- box_1, plus two pairs among boxes without goals), and box_1 <- box_2,
box_4 <- box_3 on the belt (tests/symbolic/test_symbolic_obstruction.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull

from sydebo.scenes import Belt, Box, OrientedBox, Scene, Surface, axes_xy

# Heights above a support that a top-approach volume covers: anything standing there is in the way.
TOP_VOLUME_HEIGHT = 1.0


@dataclass(frozen=True)
class ApproachModel:
    """Dimensions of the gripper's approach volumes (metres, seconds).

    open_width: finger opening (WSG-50 opened to 100 mm, notes §4.2). finger_thickness: each finger,
    along the closing direction. finger_depth: a finger's extent across it. side_standoff: how far
    behind the box centre a side approach starts (the authors' side approach runs from 0.10 m before
    to 0.04 m past its reference pose, 0.14 m in all, notes §4.2). approach_duration: time the gripper
    spends in a belt box's way, the final approach plus grasp and lift (notes §4.3: [2, 1] s moves,
    0.5 s grasp, 1 s lift).
    """

    open_width: float = 0.100
    finger_thickness: float = 0.010
    finger_depth: float = 0.025
    side_standoff: float = 0.14
    approach_duration: float = 4.5

    @property
    def span(self) -> float:
        """Width of the open gripper, outside of both fingers."""
        return self.open_width + 2 * self.finger_thickness


@dataclass(frozen=True)
class Prism:
    """A vertical prism: a convex footprint (world xy, counter-clockwise corners) between two heights."""

    footprint: np.ndarray
    z_range: tuple[float, float]

    @staticmethod
    def from_box(solid: OrientedBox) -> "Prism":
        return Prism(solid.corners_xy(), solid.z_range())

    def swept(self, offset_xy: np.ndarray) -> "Prism":
        """The volume the prism covers while translating by ``offset_xy`` (the hull of both ends)."""
        if not np.any(offset_xy):
            return self
        points = np.vstack([self.footprint, self.footprint + offset_xy])
        return Prism(points[ConvexHull(points).vertices], self.z_range)

    def intersects(self, solid: OrientedBox, tolerance: float = 1e-9) -> bool:
        """True when the prism and the box share a volume (touching does not count)."""
        (lo_a, hi_a), (lo_b, hi_b) = self.z_range, solid.z_range()
        if min(hi_a, hi_b) - max(lo_a, lo_b) <= tolerance:
            return False
        corners = solid.corners_xy()
        edges = np.roll(self.footprint, -1, axis=0) - self.footprint
        normals = np.column_stack([-edges[:, 1], edges[:, 0]])
        for axis in np.vstack([normals, solid.axes_xy()]):
            proj_a, proj_b = self.footprint @ axis, corners @ axis
            if min(proj_a.max(), proj_b.max()) - max(proj_a.min(), proj_b.min()) <= tolerance * np.linalg.norm(axis):
                return False
        return True


def approach_volumes(scene: Scene, box: Box, model: ApproachModel = ApproachModel()) -> dict[str, Prism]:
    """The volumes the gripper sweeps to reach ``box`` (keys ``top``/``side`` or ``push``), in the world
    frame at time 0 (see the module docstring for the rule)."""
    support = scene.support_of(box)
    centre = np.array(box.position[:2])
    base_z = support.top_z
    forward = scene.robot.forward_xy()
    across = np.array([-forward[1], forward[0]])
    footprint = box.solid().corners_xy() - centre
    far_face = float((footprint @ forward).max())

    def corridor(width: float) -> Prism:
        back, front = centre - model.side_standoff * forward, centre + far_face * forward
        half = width / 2 * across
        corners = np.array([back - half, front - half, front + half, back + half])
        return Prism(corners, (base_z, base_z + box.size[2]))

    if scene.graspable(box, model.open_width):
        top_axes = axes_xy(box.yaw)
        half_x = model.finger_depth / 2 * top_axes[0]
        half_y = model.span / 2 * top_axes[1]
        top = Prism(
            centre + np.array([-half_x - half_y, half_x - half_y, half_x + half_y, -half_x + half_y]),
            (base_z, base_z + TOP_VOLUME_HEIGHT),
        )
        volumes = {"top": top, "side": corridor(model.span)}
    else:
        box_width = float(np.ptp(footprint @ across))
        volumes = {"push": corridor(max(model.span, box_width))}
    sweep = _belt_sweep(support, model)
    return {mode: volume.swept(sweep) for mode, volume in volumes.items()}


def _belt_sweep(support: Surface, model: ApproachModel) -> np.ndarray:
    """How far downstream, in the support frame, the world-fixed gripper sweeps during an approach."""
    if not isinstance(support, Belt):
        return np.zeros(2)
    return np.array(support.velocity[:2]) * model.approach_duration


def obstructions(scene: Scene, model: ApproachModel = ApproachModel()) -> frozenset[tuple[str, str]]:
    """All pairs ``(a, b)`` such that box b obstructs box a (so ``(unobstructed a b)`` is false)."""
    boxes = scene.boxes
    supports = [scene.support_of(box).name for box in boxes]
    solids = [box.solid() for box in boxes]
    centres = np.array([box.position[:2] for box in boxes])
    radii = np.array([np.linalg.norm(box.size[:2]) / 2 for box in boxes])
    pairs = set()
    for i, box in enumerate(boxes):
        for volume in approach_volumes(scene, box, model).values():
            # Bounding-circle prefilter, then the exact test.
            reach = np.linalg.norm(volume.footprint - volume.footprint.mean(axis=0), axis=1).max()
            near = np.linalg.norm(centres - volume.footprint.mean(axis=0), axis=1) < reach + radii
            for j in np.flatnonzero(near):
                if j != i and supports[j] == supports[i] and volume.intersects(solids[j]):
                    pairs.add((box.name, boxes[j].name))
    return frozenset(pairs)
