"""An independent clearance check of plans: Pinocchio places the URDF's exact collision geometry at every
knot and coal measures its signed distance to every solid of the scene (`sydebo.collision.scene_obstacles`)."""

import math

import coal
import numpy as np
import pinocchio
import torch

from sydebo.collision import FINGER_LINKS, base_pose, scene_obstacles
from sydebo.spatial import quaternion_to_matrix
from sydebo.trajectory import as_rundata

REQUEST = coal.DistanceRequest()
REQUEST.enable_signed_distance = True


def pin_geometry(robot):
    """(Pinocchio model, its collision geometry model) of the robot's URDF."""
    model = pinocchio.buildModelFromUrdf(robot.urdf_path)
    return model, pinocchio.buildGeomFromUrdf(model, robot.urdf_path, pinocchio.GeometryType.COLLISION)


def pin_placements(geometry, q: np.ndarray, base: np.ndarray) -> list[np.ndarray]:
    """World poses [4, 4] of every URDF collision element at q, placed by Pinocchio."""
    model, geometry_model = geometry
    data, geometry_data = model.createData(), geometry_model.createData()
    pinocchio.updateGeometryPlacements(model, data, geometry_model, geometry_data, q)
    return [base @ placement.homogeneous for placement in geometry_data.oMg]


def coal_transform(pose: np.ndarray):
    return coal.Transform3s(np.ascontiguousarray(pose[:3, :3]), np.ascontiguousarray(pose[:3, 3]))


def coal_distance(shape_a, placement_a, shape_b, placement_b) -> float:
    """coal's signed distance between two shapes at two `coal.Transform3s` placements."""
    return coal.distance(shape_a, placement_a, shape_b, placement_b, REQUEST, coal.DistanceResult())


def _link_of(geometry_object) -> str:
    return geometry_object.name.rsplit("_", 1)[0]  # Pinocchio names the elements <link>_<index>


def _pieces(segment) -> list[tuple[int, int]]:
    """(first, last) knot of every optimised piece of an action's segment (the planner's ``info["pieces"]``),
    or the whole segment."""
    pieces = (segment.info or {}).get("pieces")
    if not pieces or sum(piece["N"] for piece in pieces) != len(segment.t) - 1:
        return [(0, len(segment.t) - 1)]
    bounds = np.cumsum([0] + [piece["N"] for piece in pieces])
    return list(zip(bounds[:-1].tolist(), bounds[1:].tolist()))


def plan_clearance(plan, scene, robot, margin: float) -> tuple[float, str, str, str, float]:
    """The worst pair of a plan against the margin, measured by coal: (distance - required (m), part,
    obstacle, action, time). Per optimised piece of every segment and pair (a URDF element on a moving link,
    or the held box, against a solid) the required distance is the margin, or the pair's distance at the
    piece's first or last knot if that is less (contacts the action makes or breaks); the fingers are not checked against the boxes the
    action names, a held box against nothing it was lifted from or set down on beyond that rule."""
    run = as_rundata(plan)
    geometry = pin_geometry(robot)
    base = base_pose(scene).numpy()
    moving = [i for i, element in enumerate(geometry[1].geometryObjects) if element.parentJoint > 0]
    boxes = {box.name for box in scene.boxes}
    last: dict[str, torch.Tensor] = {}
    worst = (math.inf, "", "", "", math.nan)
    for segment in run.segments:
        recorded = {name: torch.as_tensor(pose, dtype=torch.float64) for name, pose in segment.object_poses.items()}
        poses = {name: pose.expand(len(segment.t), 7) for name, pose in last.items()} | recorded
        held = segment.held_object
        obstacles = scene_obstacles(scene, poses, torch.as_tensor(segment.t, dtype=torch.float64),
                                    exclude=() if held is None else (held,))
        named = boxes & set(segment.action.strip("()").split()) | ({held} if held else set())
        solids = [coal.Box(*size.tolist()) for size in obstacles.size]
        distance = {}  # (part, obstacle) -> [K]
        for k, q in enumerate(np.asarray(segment.q)):
            placements = pin_placements(geometry, q, base)
            parts = [(_link_of(geometry[1].geometryObjects[i]), geometry[1].geometryObjects[i].geometry,
                      coal_transform(placements[i])) for i in moving]
            if held is not None:
                pose = recorded[held][k]
                parts.append((held, coal.Box(*scene.box(held).size),
                              coal.Transform3s(quaternion_to_matrix(pose[3:]).numpy(), pose[:3].numpy())))
            for o, name in enumerate(obstacles.names):
                at = coal.Transform3s(obstacles.rotation[k, o].numpy(), obstacles.centre[k, o].numpy())
                for index, (part, shape, placement) in enumerate(parts):
                    if part in FINGER_LINKS and name in named:
                        continue
                    distance.setdefault((index, part, name), []).append(coal_distance(shape, placement, solids[o], at))
        for (_, part, name), values in distance.items():
            for start, end in _pieces(segment):
                piece = np.array(values[start:end + 1])
                required = min(margin, piece[0], piece[-1])
                k = int(np.argmin(piece - required))
                if piece[k] - required < worst[0]:
                    worst = (float(piece[k] - required), part, name, segment.action, float(segment.t[start + k]))
        last.update({name: pose[-1] for name, pose in recorded.items()})
    return worst
