"""Robot model: a URDF kinematic tree as tensors, with limits and named frames.

``load_robot("iiwa7")`` reads ``data/robots/iiwa7.urdf`` and the planning limits in
``data/robots/iiwa7_limits.yaml``. The parser follows the conventions that Pinocchio applies to the
same file, so the two models agree body for body:

* one *body* per movable joint, in depth-first order of the URDF tree (the root link is the fixed
  base, body index -1); fixed joints are merged into their parent body -- their links' inertias are
  added to it and their links become *frames*;
* a body's frame is its joint's frame, i.e. the child link's URDF frame;
* ``joint_rotation[i]``/``joint_translation[i]`` place joint i's frame in its parent body's frame at
  q = 0; the joint turns (``revolute``, ``continuous``) about ``axis[i]``, a unit vector in its frame.

Spatial quantities use Featherstone's convention: motion vectors are (angular, linear) and forces
(moment, force), both in body coordinates about the body origin.
"""

from __future__ import annotations

import dataclasses
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import torch
import yaml

from .datafiles import ROBOTS_DIR, resolve
from .errors import SydeboError
from .spatial import rpy_to_matrix, skew

STANDARD_GRAVITY = 9.81  # m/s^2, the magnitude every model of this package uses
GRAVITY = (0.0, 0.0, -STANDARD_GRAVITY)


class RobotModelError(SydeboError):
    """A robot description (URDF or limits YAML) is missing, malformed or unsupported."""


@dataclasses.dataclass(frozen=True)
class Frame:
    """A named frame rigidly attached to ``body`` (-1: the fixed base) at (rotation, translation)."""

    name: str
    body: int
    rotation: torch.Tensor  # [3, 3], frame axes in body coordinates
    translation: torch.Tensor  # [3], frame origin in body coordinates


@dataclasses.dataclass(frozen=True)
class PlanningLimits:
    """Symmetric boxes used by the trajectory optimiser: |q| <= q_max, |qd| <= qd_max, |tau| <= tau_max.

    ``q_max`` is already intersected with the URDF position limits.
    """

    q_max: torch.Tensor
    qd_max: torch.Tensor
    tau_max: torch.Tensor

    def to(self, device=None, dtype=None) -> "PlanningLimits":
        return PlanningLimits(*(t.to(device=device, dtype=dtype) for t in dataclasses.astuple(self)))

    def intersection(self, other: "PlanningLimits") -> "PlanningLimits":
        """The boxes that satisfy both: the smaller bound of each."""
        return PlanningLimits(*(torch.minimum(a, b) for a, b in zip(dataclasses.astuple(self), dataclasses.astuple(other))))


@dataclasses.dataclass(frozen=True)
class RobotModel:
    """A fixed-base kinematic tree of revolute joints, as tensors (see the module docstring)."""

    name: str
    urdf_path: str
    joint_names: tuple[str, ...]
    parents: tuple[int, ...]  # parent body of each body, -1 for the base
    joint_rotation: torch.Tensor  # [n, 3, 3]
    joint_translation: torch.Tensor  # [n, 3]
    axis: torch.Tensor  # [n, 3]
    mass: torch.Tensor  # [n] body masses (merged fixed links included)
    first_moment: torch.Tensor  # [n, 3] mass * centre of mass, body coordinates
    inertia_origin: torch.Tensor  # [n, 3, 3] rotational inertia about the body origin
    spatial_inertia: torch.Tensor  # [n, 6, 6] Featherstone spatial inertia
    q_lower: torch.Tensor  # [n] URDF position limits
    q_upper: torch.Tensor
    velocity_limit: torch.Tensor  # [n] URDF velocity limits
    effort_limit: torch.Tensor  # [n] URDF effort limits
    damping: torch.Tensor  # [n] URDF viscous damping (not part of `sydebo.dynamics`; see docs/robot.md)
    gravity: torch.Tensor  # [3] world gravity in the base frame
    frames: dict[str, Frame]
    planning_limits: PlanningLimits
    contact_limits: PlanningLimits | None = None  # tighter torque box used with a held object
    tcp_frame: str | None = None  # the tool centre point: the frame that grasps, places and pushes

    @property
    def nq(self) -> int:
        return len(self.parents)

    nv = nu = nq

    @property
    def nx(self) -> int:
        return 2 * self.nq

    @property
    def dtype(self) -> torch.dtype:
        return self.mass.dtype

    @property
    def device(self) -> torch.device:
        return self.mass.device

    @property
    def is_chain(self) -> bool:
        return all(p == i - 1 for i, p in enumerate(self.parents))

    @property
    def axis_is_z(self) -> bool:
        """True when every joint turns about its frame's z axis (lets dynamics skip a rotation)."""
        z = torch.tensor([0.0, 0.0, 1.0], dtype=self.axis.dtype, device=self.axis.device)
        return bool(torch.allclose(self.axis, z.expand_as(self.axis)))

    def frame(self, name: str) -> Frame:
        try:
            return self.frames[name]
        except KeyError:
            known = ", ".join(sorted(self.frames))
            raise KeyError(f"robot {self.name!r} has no frame {name!r}; known frames: {known}") from None

    def to(self, device=None, dtype=None) -> "RobotModel":
        """A copy with every tensor on ``device`` and floating tensors in ``dtype``."""

        def move(value):
            if isinstance(value, torch.Tensor):
                return value.to(device=device, dtype=dtype if value.is_floating_point() else None)
            if isinstance(value, Frame):
                return dataclasses.replace(value, rotation=move(value.rotation), translation=move(value.translation))
            if isinstance(value, PlanningLimits):
                return value.to(device=device, dtype=dtype)
            if isinstance(value, dict):
                return {k: move(v) for k, v in value.items()}
            return value

        return dataclasses.replace(self, **{f.name: move(getattr(self, f.name)) for f in dataclasses.fields(self)})


# --------------------------------------------------------------------------------------------------
# URDF parsing


@dataclasses.dataclass(frozen=True)
class Shape:
    """A primitive geometry of a URDF link's ``<visual>`` or ``<collision>`` element."""

    link: str
    kind: str  # "box", "cylinder", "sphere"
    size: tuple[float, ...]  # box: (x, y, z); cylinder: (radius, length); sphere: (radius,)
    origin: np.ndarray  # 4x4 pose in the link frame
    colour: int | None  # 0xRRGGBB of a visual's material (None: none given, or a collision shape)


def _rgb(rgba: str) -> int:
    r, g, b = (min(255, max(0, int(round(float(v) * 255)))) for v in rgba.split()[:3])
    return (r << 16) | (g << 8) | b


def urdf_shapes(urdf_path: str | Path, element: str = "visual") -> list[Shape]:
    """The primitive geometries of a URDF's ``element`` ("visual" or "collision") entries, link by link;
    a mesh or another non-primitive geometry raises `RobotModelError`."""
    if element not in ("visual", "collision"):
        raise ValueError(f"element must be 'visual' or 'collision', got {element!r}")
    path = Path(urdf_path)
    root = ET.parse(path).getroot()
    materials = {m.get("name"): _rgb(m.find("color").get("rgba")) for m in root.findall("material")
                 if m.find("color") is not None}
    shapes = []
    for link in root.findall("link"):
        for entry in link.findall(element):
            rotation, translation = _origin(entry.find("origin"), f"link {link.get('name')!r} {element}", path)
            origin = np.eye(4)
            origin[:3, :3], origin[:3, 3] = rotation.numpy(), translation.numpy()
            colour = None
            material = entry.find("material")
            if material is not None:
                colour = materials.get(material.get("name"))
                if material.find("color") is not None:
                    colour = _rgb(material.find("color").get("rgba"))
            geometry = entry.find("geometry")[0]
            if geometry.tag == "box":
                size = tuple(float(v) for v in geometry.get("size").split())
            elif geometry.tag == "cylinder":
                size = (float(geometry.get("radius")), float(geometry.get("length")))
            elif geometry.tag == "sphere":
                size = (float(geometry.get("radius")),)
            else:
                raise RobotModelError(f"{path}: link {link.get('name')} has a {geometry.tag} {element}; "
                                      f"only primitives (box, cylinder, sphere) are supported")
            shapes.append(Shape(link.get("name"), geometry.tag, size, origin, colour))
    return shapes


def _floats(text: str | None, count: int, what: str, path: Path) -> list[float]:
    values = (text or " ".join(["0"] * count)).split()
    try:
        parsed = [float(v) for v in values]
    except ValueError:
        raise RobotModelError(f"{path}: {what} must be {count} numbers, got {text!r}") from None
    if len(parsed) != count:
        raise RobotModelError(f"{path}: {what} must be {count} numbers, got {text!r}")
    return parsed


def _origin(element: ET.Element | None, what: str, path: Path) -> tuple[torch.Tensor, torch.Tensor]:
    if element is None:
        return torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64)
    xyz = _floats(element.get("xyz"), 3, f"{what} origin xyz", path)
    rpy = _floats(element.get("rpy"), 3, f"{what} origin rpy", path)
    return rpy_to_matrix(*rpy), torch.tensor(xyz, dtype=torch.float64)


def _link_inertia(link: ET.Element, path: Path) -> tuple[float, torch.Tensor, torch.Tensor]:
    """(mass, centre of mass, inertia about the COM in link axes) of a URDF link; zeros if absent."""
    inertial = link.find("inertial")
    if inertial is None:
        return 0.0, torch.zeros(3, dtype=torch.float64), torch.zeros(3, 3, dtype=torch.float64)
    name = link.get("name")
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    if mass_el is None or inertia_el is None:
        raise RobotModelError(f"{path}: link {name!r} has <inertial> without <mass> or <inertia>")
    mass = _floats(mass_el.get("value"), 1, f"link {name!r} mass", path)[0]
    if mass < 0:
        raise RobotModelError(f"{path}: link {name!r} has negative mass {mass}")
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    try:
        ixx, ixy, ixz, iyy, iyz, izz = (float(inertia_el.get(k, "0")) for k in keys)
    except ValueError:
        raise RobotModelError(f"{path}: link {name!r} has a non-numeric inertia entry") from None
    rotation, com = _origin(inertial.find("origin"), f"link {name!r} inertial", path)
    inertia = torch.tensor([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]], dtype=torch.float64)
    return mass, com, rotation @ inertia @ rotation.T


def _parse_urdf(path: Path):
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise RobotModelError(f"URDF not found: {path}") from None
    except ET.ParseError as error:
        raise RobotModelError(f"malformed URDF {path}: {error}") from None
    if root.tag != "robot":
        raise RobotModelError(f"{path}: root element is <{root.tag}>, expected <robot>")
    links = {}
    for link in root.findall("link"):
        name = link.get("name")
        if not name:
            raise RobotModelError(f"{path}: a <link> has no name")
        links[name] = link
    joints = root.findall("joint")
    children: dict[str, list[ET.Element]] = {name: [] for name in links}
    child_links = set()
    for joint in joints:
        jname = joint.get("name")
        parent, child = joint.find("parent"), joint.find("child")
        if parent is None or child is None:
            raise RobotModelError(f"{path}: joint {jname!r} needs <parent link=...> and <child link=...>")
        for role, element in (("parent", parent), ("child", child)):
            if element.get("link") not in links:
                raise RobotModelError(f"{path}: joint {jname!r} names unknown {role} link {element.get('link')!r}")
        children[parent.get("link")].append(joint)
        child_links.add(child.get("link"))
    roots = [name for name in links if name not in child_links]
    if len(roots) != 1:
        raise RobotModelError(f"{path}: expected one root link, found {roots}")
    return root.get("name", path.stem), links, children, roots[0]


def _spatial_inertia(mass: torch.Tensor, h: torch.Tensor, inertia_origin: torch.Tensor) -> torch.Tensor:
    """Featherstone 6x6 spatial inertia [[I_o, h x], [-h x, m 1]] (motion (w, v) -> momentum (n, f))."""
    hx = skew(h)
    eye = torch.eye(3, dtype=mass.dtype).expand(*mass.shape, 3, 3)
    top = torch.cat([inertia_origin, hx], -1)
    bottom = torch.cat([-hx, mass[..., None, None] * eye], -1)
    return torch.cat([top, bottom], -2)


def _load_limits(path: Path, q_limit: torch.Tensor) -> tuple[PlanningLimits, PlanningLimits | None, str | None]:
    try:
        spec = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise RobotModelError(f"planning limits not found: {path}") from None
    except yaml.YAMLError as error:
        raise RobotModelError(f"malformed limits YAML {path}: {error}") from None
    n = q_limit.shape[0]

    def vector(section: dict, key: str, name: str) -> torch.Tensor:
        if key not in section:
            raise RobotModelError(f"{path}: section {name!r} lacks {key!r}")
        value = section[key]
        values = [float(value)] * n if isinstance(value, (int, float)) else [float(v) for v in value]
        if len(values) != n or any(v <= 0 for v in values):
            raise RobotModelError(f"{path}: {name}.{key} must be a positive number or {n} positive numbers")
        return torch.tensor(values, dtype=torch.float64)

    def section(name: str) -> PlanningLimits:
        block = spec.get(name)
        if not isinstance(block, dict):
            raise RobotModelError(f"{path}: missing section {name!r}")
        q_max = torch.minimum(vector(block, "q_max", name), q_limit)
        return PlanningLimits(q_max, vector(block, "qd_max", name), vector(block, "tau_max", name))

    if not isinstance(spec, dict):
        raise RobotModelError(f"{path}: expected a mapping with 'free_motion' (and optional 'contact') limits")
    tcp = spec.get("tcp_frame")
    if tcp is not None and not isinstance(tcp, str):
        raise RobotModelError(f"{path}: tcp_frame must be a frame name, got {tcp!r}")
    return section("free_motion"), (section("contact") if "contact" in spec else None), tcp


def load_robot(name: str = "iiwa7", dtype: torch.dtype = torch.float64, device="cpu",
               limits: str | Path | None = None) -> RobotModel:
    """Load a robot by name (``data/robots/NAME.urdf``) or URDF path.

    Planning limits (and the tool centre point's frame, ``tcp_frame``) come from ``NAME_limits.yaml``
    next to the URDF unless ``limits`` gives a path.
    """
    path = resolve(name, ROBOTS_DIR, "robot", RobotModelError, suffix=".urdf")
    robot_name, links, children, root = _parse_urdf(path)

    joint_names, parents, rotations, translations, axes = [], [], [], [], []
    q_lo, q_hi, vel, eff, damp = [], [], [], [], []
    # per body: accumulated (mass, first moment, inertia about origin), in body coordinates
    masses: list[float] = []
    moments: list[torch.Tensor] = []
    inertias: list[torch.Tensor] = []
    frames: dict[str, Frame] = {}

    def add_link(link_name: str, body: int, rotation: torch.Tensor, translation: torch.Tensor):
        """Attach a link's inertia and frame to ``body`` at (rotation, translation)."""
        frames[link_name] = Frame(link_name, body, rotation, translation)
        if body < 0:
            return
        mass, com, inertia_com = _link_inertia(links[link_name], path)
        c = rotation @ com + translation
        inertia = rotation @ inertia_com @ rotation.T - mass * skew(c) @ skew(c)
        masses[body] += mass
        moments[body] = moments[body] + mass * c
        inertias[body] = inertias[body] + inertia

    def visit(link_name: str, body: int, rotation: torch.Tensor, translation: torch.Tensor):
        add_link(link_name, body, rotation, translation)
        for joint in children[link_name]:
            jname, jtype = joint.get("name"), joint.get("type")
            child = joint.find("child").get("link")
            j_rot, j_trans = _origin(joint.find("origin"), f"joint {jname!r}", path)
            placement_rot, placement_trans = rotation @ j_rot, rotation @ j_trans + translation
            if jtype == "fixed":
                visit(child, body, placement_rot, placement_trans)
                continue
            if jtype not in ("revolute", "continuous"):
                raise RobotModelError(f"{path}: joint {jname!r} has type {jtype!r}; supported: revolute, continuous, fixed")
            axis = torch.tensor(_floats((joint.find("axis").get("xyz") if joint.find("axis") is not None else "1 0 0"),
                                        3, f"joint {jname!r} axis", path), dtype=torch.float64)
            if axis.norm() < 1e-12:
                raise RobotModelError(f"{path}: joint {jname!r} has a zero axis")
            limit = joint.find("limit")
            if jtype == "revolute" and limit is None:
                raise RobotModelError(f"{path}: revolute joint {jname!r} needs a <limit>")

            def attr(key: str, default: float) -> float:
                if limit is None or limit.get(key) is None:
                    return default
                return _floats(limit.get(key), 1, f"joint {jname!r} limit {key}", path)[0]

            dynamics = joint.find("dynamics")
            joint_names.append(jname)
            parents.append(body)
            rotations.append(placement_rot)
            translations.append(placement_trans)
            axes.append(axis / axis.norm())
            lower, upper = (attr("lower", -math.inf), attr("upper", math.inf)) if jtype == "revolute" else (-math.inf, math.inf)
            q_lo.append(lower)
            q_hi.append(upper)
            vel.append(attr("velocity", math.inf))
            eff.append(attr("effort", math.inf))
            damp.append(float(dynamics.get("damping", 0.0)) if dynamics is not None else 0.0)
            masses.append(0.0)
            moments.append(torch.zeros(3, dtype=torch.float64))
            inertias.append(torch.zeros(3, 3, dtype=torch.float64))
            visit(child, len(parents) - 1, torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))

    visit(root, -1, torch.eye(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    if not parents:
        raise RobotModelError(f"{path}: no movable joints")

    mass = torch.tensor(masses, dtype=torch.float64)
    first_moment = torch.stack(moments)
    inertia_origin = torch.stack(inertias)
    q_lower, q_upper = torch.tensor(q_lo, dtype=torch.float64), torch.tensor(q_hi, dtype=torch.float64)
    limits_path = Path(limits) if limits is not None else path.with_name(f"{path.stem}_limits.yaml")
    planning, contact, tcp_frame = _load_limits(limits_path, torch.minimum(-q_lower, q_upper))
    if tcp_frame is not None and tcp_frame not in frames:
        raise RobotModelError(f"{limits_path}: tcp_frame {tcp_frame!r} is not a link of {path.name}")
    model = RobotModel(
        name=robot_name,
        urdf_path=str(path),
        joint_names=tuple(joint_names),
        parents=tuple(parents),
        joint_rotation=torch.stack(rotations),
        joint_translation=torch.stack(translations),
        axis=torch.stack(axes),
        mass=mass,
        first_moment=first_moment,
        inertia_origin=inertia_origin,
        spatial_inertia=_spatial_inertia(mass, first_moment, inertia_origin),
        q_lower=q_lower,
        q_upper=q_upper,
        velocity_limit=torch.tensor(vel, dtype=torch.float64),
        effort_limit=torch.tensor(eff, dtype=torch.float64),
        damping=torch.tensor(damp, dtype=torch.float64),
        gravity=torch.tensor(GRAVITY, dtype=torch.float64),
        frames=frames,
        planning_limits=planning,
        contact_limits=contact,
        tcp_frame=tcp_frame,
    )
    return model.to(device=device, dtype=dtype)


def with_payload(robot: RobotModel, frame: str, pose, mass: float, inertia) -> RobotModel:
    """The robot carrying a rigid payload: a body of ``mass`` (kg) and principal ``inertia`` (3 values,
    kg m², about its centre in its own axes) whose centre and axes are ``pose`` (4x4) in ``frame``'s
    coordinates, merged into the body that carries ``frame`` (composite rigid body: mass, first moment
    m c and rotational inertia about the body origin R I Rᵀ + m (|c|² 1 − c cᵀ) add up). A box held
    rigidly by the gripper is such a payload. The limits and frames are the robot's."""
    spec = robot.frame(frame)
    if spec.body < 0:
        raise ValueError(f"frame {frame!r} is fixed to the base: a payload there does not move with the arm")
    if mass < 0 or len(inertia) != 3 or min(inertia) < 0:
        raise ValueError(f"payload needs mass >= 0 and 3 principal inertias >= 0, got {mass}, {inertia}")
    dtype, device = robot.dtype, robot.device
    pose = torch.as_tensor(pose, dtype=dtype, device=device)
    rotation = spec.rotation.to(dtype) @ pose[:3, :3]  # payload axes in body coordinates
    centre = spec.rotation.to(dtype) @ pose[:3, 3] + spec.translation.to(dtype)
    i = spec.body
    m = torch.as_tensor(mass, dtype=dtype, device=device)
    eye = torch.eye(3, dtype=dtype, device=device)
    about_origin = (rotation @ torch.diag(torch.as_tensor(inertia, dtype=dtype, device=device)) @ rotation.T
                    + m * (centre @ centre * eye - torch.outer(centre, centre)))
    masses, moments, inertias = robot.mass.clone(), robot.first_moment.clone(), robot.inertia_origin.clone()
    masses[i] += m
    moments[i] += m * centre
    inertias[i] += about_origin
    return dataclasses.replace(robot, mass=masses, first_moment=moments, inertia_origin=inertias,
                               spatial_inertia=_spatial_inertia(masses, moments, inertias))
