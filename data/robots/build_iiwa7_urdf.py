"""Write ``iiwa7.urdf``: the KUKA LBR iiwa 7 R800 with a Schunk WSG-50 gripper as a rigid payload.

The numbers are the published physical facts of the arm as the SyDeBO authors used it (IIWA7 link
masses, centres of mass, principal inertias, joint origins and axes; see docs/robot.md for the
sources and every deliberate deviation). Run ``python data/robots/build_iiwa7_urdf.py`` to
regenerate the URDF; ``tests/test_robot.py`` checks the checked-in file equals this script's output.

Frames: the base ``iiwa_link_0`` is the robot's root (the scene places it in the world). Every joint
turns about its local z axis. On the flange (``iiwa_link_7``):

* ``iiwa_link_ee`` -- the IK end effector, 45 mm out along the flange normal, its x axis along the
  normal (the orientation convention of the authors' IK targets);
* ``wsg_50_connector`` (17.5 mm adapter) and ``wsg_50_base`` (the gripper body) -- rigid payload;
* ``wsg_50_finger_left`` / ``wsg_50_finger_right`` -- the fingers, fixed at the open width;
* ``wsg_fingertip_left`` / ``wsg_fingertip_right`` -- the centres of the finger pads, and
  ``wsg_tcp`` midway between them (the grasp point); all oriented like ``iiwa_link_ee``, so their
  x axis is the approach direction and their y axis points from the right to the left finger.
"""

from __future__ import annotations

import math
from pathlib import Path

PI = math.pi
HALF_PI = math.pi / 2

# name, mass [kg], COM xyz [m], principal inertia about the COM (Ixx, Iyy, Izz) [kg m^2]
LINKS = [
    ("iiwa_link_0", 5.0, (-0.1, 0.0, 0.07), (0.05, 0.06, 0.03)),
    ("iiwa_link_1", 4.0, (0.0, -0.03, 0.12), (0.1, 0.09, 0.02)),
    ("iiwa_link_2", 4.0, (0.0003, 0.059, 0.042), (0.05, 0.018, 0.044)),
    ("iiwa_link_3", 3.0, (0.0, 0.03, 0.13), (0.08, 0.075, 0.01)),
    ("iiwa_link_4", 2.7, (0.0, 0.067, 0.034), (0.03, 0.01, 0.029)),
    ("iiwa_link_5", 1.7, (0.0001, 0.021, 0.076), (0.02, 0.018, 0.005)),
    ("iiwa_link_6", 1.8, (0.0, 0.0006, 0.0004), (0.005, 0.0036, 0.0047)),
    ("iiwa_link_7", 0.3, (0.0, 0.0, 0.02), (0.001, 0.001, 0.001)),
]

# joint origin in the parent link (xyz, rpy) and position limit [rad]
JOINTS = [
    ((0.0, 0.0, 0.15), (0.0, 0.0, 0.0), 2.96706),
    ((0.0, 0.0, 0.19), (HALF_PI, 0.0, PI), 2.09440),
    ((0.0, 0.21, 0.0), (HALF_PI, 0.0, PI), 2.96706),
    ((0.0, 0.0, 0.19), (HALF_PI, 0.0, 0.0), 2.09440),
    ((0.0, 0.21, 0.0), (-HALF_PI, PI, 0.0), 3.05433),
    ((0.0, 0.0607, 0.19), (HALF_PI, 0.0, 0.0), 2.09440),
    ((0.0, 0.081, 0.0607), (-HALF_PI, PI, 0.0), 3.05433),
]
# KUKA LBR iiwa 7 R800 data sheet: maximum joint speed [rad/s] and maximum torque [N m].
VELOCITY_LIMITS = (1.71, 1.71, 1.75, 2.27, 2.44, 3.14, 3.14)
EFFORT_LIMITS = (176.0, 176.0, 110.0, 110.0, 110.0, 40.0, 40.0)
JOINT_DAMPING = 0.5  # N m s/rad, as in the authors' model; see docs/robot.md for who applies it

# Link shapes for meshcat and collision: (radius, start point, end point) of the link's main
# cylinder in the link frame, i.e. from the joint origin to the next joint origin.
LINK_CYLINDERS = [
    (0.07, (0.0, 0.0, 0.0), (0.0, 0.0, 0.15)),
    (0.065, (0.0, 0.0, 0.0), (0.0, 0.0, 0.19)),
    (0.065, (0.0, 0.0, 0.0), (0.0, 0.21, 0.0)),
    (0.06, (0.0, 0.0, 0.0), (0.0, 0.0, 0.19)),
    (0.06, (0.0, 0.0, 0.0), (0.0, 0.21, 0.0)),
    (0.055, (0.0, 0.0, 0.0), (0.0, 0.0607, 0.19)),
    (0.05, (0.0, 0.0, 0.0), (0.0, 0.081, 0.0607)),
    (0.045, (0.0, 0.0, 0.0), (0.0, 0.0, 0.045)),
]

# Gripper (all along the flange normal, the link-7 z axis).
FLANGE_Z = 0.045
CONNECTOR = dict(mass=0.031852, radius=0.0375, length=0.0175)
# WSG-50 body: mass from the data sheet, COM 49.133 mm behind the finger-base plane (published);
# the box is the body's outer size. The published inertia (0.163 kg m^2) is unphysical for a 1 kg
# body of this size, so the inertia is that of a solid box of the body's size and mass.
WSG_BODY = dict(mass=0.988882, size=(0.05, 0.146, 0.072), com_behind_front=0.049133)
WSG_FINGER = dict(mass=0.05, size=(0.02, 0.02, 0.0685), open_width=0.1, pad_depth=0.065)


def _fmt(values) -> str:
    return " ".join(repr(float(v)) for v in values)


def _box_inertia(mass: float, size) -> tuple[float, float, float]:
    a, b, c = size
    return (mass * (b * b + c * c) / 12, mass * (a * a + c * c) / 12, mass * (a * a + b * b) / 12)


def _cylinder_inertia(mass: float, radius: float, length: float) -> tuple[float, float, float]:
    radial = mass * (3 * radius * radius + length * length) / 12
    return (radial, radial, mass * radius * radius / 2)


def _inertial(mass: float, com, principal) -> str:
    ixx, iyy, izz = principal
    return (
        f'    <inertial>\n      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>\n      <mass value="{mass:.10g}"/>\n'
        f'      <inertia ixx="{ixx:.10g}" ixy="0" ixz="0" iyy="{iyy:.10g}" iyz="0" izz="{izz:.10g}"/>\n'
        "    </inertial>\n"
    )


def _cylinder_between(radius: float, start, end) -> tuple[tuple, tuple, float]:
    """Origin (xyz, rpy) and length of a URDF cylinder (axis z) spanning start -> end."""
    d = [e - s for s, e in zip(start, end)]
    length = math.sqrt(sum(c * c for c in d))
    centre = tuple((s + e) / 2 for s, e in zip(start, end))
    # Rotate z onto d: roll about x by -atan2(dy, dz') then no pitch is needed when dx == 0.
    assert abs(d[0]) < 1e-12, "link cylinders lie in their link's y-z plane"
    roll = -math.atan2(d[1], d[2])
    return centre, (roll, 0.0, 0.0), length


def _shape(kind: str, xyz, rpy, geometry: str, colour: str | None = None) -> str:
    material = f'\n      <material name="{colour}"/>' if colour and kind == "visual" else ""
    return (
        f'    <{kind}>\n      <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n'
        f"      <geometry>{geometry}</geometry>{material}\n    </{kind}>\n"
    )


def _collision_spheres(radius: float, start, end, count: int = 3) -> str:
    """Spheres along the link's axis: a cheap, conservative collision model for the planner."""
    out = ""
    for k in range(count):
        t = k / (count - 1)
        centre = tuple(s + t * (e - s) for s, e in zip(start, end))
        out += _shape("collision", centre, (0, 0, 0), f'<sphere radius="{radius:.10g}"/>')
    return out


def _fixed_joint(name: str, parent: str, child: str, xyz, rpy=(0.0, 0.0, 0.0)) -> str:
    return (
        f'  <joint name="{name}" type="fixed">\n    <parent link="{parent}"/>\n    <child link="{child}"/>\n'
        f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>\n  </joint>\n'
    )


def build_urdf() -> str:
    out = [
        '<?xml version="1.0"?>\n',
        "<!-- Generated by data/robots/build_iiwa7_urdf.py: edit that script, not this file. -->\n",
        '<robot name="iiwa7">\n',
        '  <material name="kuka_orange"><color rgba="1.0 0.42 0.04 1.0"/></material>\n',
        '  <material name="kuka_grey"><color rgba="0.7 0.7 0.7 1.0"/></material>\n',
        '  <material name="wsg_dark"><color rgba="0.2 0.2 0.22 1.0"/></material>\n',
    ]
    for index, (name, mass, com, principal) in enumerate(LINKS):
        radius, start, end = LINK_CYLINDERS[index]
        centre, rpy, length = _cylinder_between(radius, start, end)
        colour = "kuka_orange" if index in (2, 4, 6) else "kuka_grey"
        out.append(f'  <link name="{name}">\n')
        out.append(_inertial(mass, com, principal))
        out.append(_shape("visual", centre, rpy, f'<cylinder radius="{radius}" length="{length:.10g}"/>', colour))
        out.append(_shape("visual", start, (0, 0, 0), f'<sphere radius="{radius}"/>', colour))
        out.append(_collision_spheres(radius, start, end))
        out.append("  </link>\n")
        if index == 0:
            continue
        xyz, joint_rpy, limit = JOINTS[index - 1]
        out.append(
            f'  <joint name="iiwa_joint_{index}" type="revolute">\n'
            f'    <parent link="{LINKS[index - 1][0]}"/>\n    <child link="{name}"/>\n'
            f'    <origin xyz="{_fmt(xyz)}" rpy="{_fmt(joint_rpy)}"/>\n    <axis xyz="0 0 1"/>\n'
            f'    <limit lower="{-limit:.10g}" upper="{limit:.10g}" effort="{EFFORT_LIMITS[index - 1]:.10g}" '
            f'velocity="{VELOCITY_LIMITS[index - 1]:.10g}"/>\n'
            f'    <dynamics damping="{JOINT_DAMPING}" friction="0"/>\n  </joint>\n'
        )

    # End-effector frame of the authors' IK: x axis along the flange normal.
    ee_rpy = (0.0, -HALF_PI, 0.0)
    out.append('  <link name="iiwa_link_ee"/>\n')
    out.append(_fixed_joint("iiwa_joint_ee", "iiwa_link_7", "iiwa_link_ee", (0, 0, FLANGE_Z), ee_rpy))

    connector_len = CONNECTOR["length"]
    out.append('  <link name="wsg_50_connector">\n')
    out.append(
        _inertial(CONNECTOR["mass"], (0, 0, connector_len / 2),
                  _cylinder_inertia(CONNECTOR["mass"], CONNECTOR["radius"], connector_len))
    )
    cyl = f'<cylinder radius="{CONNECTOR["radius"]}" length="{connector_len}"/>'
    out.append(_shape("visual", (0, 0, connector_len / 2), (0, 0, 0), cyl, "wsg_dark"))
    out.append("  </link>\n")
    out.append(_fixed_joint("wsg_50_connector_joint", "iiwa_link_7", "wsg_50_connector", (0, 0, FLANGE_Z)))

    # Gripper body frame: origin on the mounting face, z along the flange normal, y = finger travel.
    body_depth = WSG_BODY["size"][2]
    front = body_depth
    out.append('  <link name="wsg_50_base">\n')
    out.append(
        _inertial(WSG_BODY["mass"], (0, 0, front - WSG_BODY["com_behind_front"]),
                  _box_inertia(WSG_BODY["mass"], WSG_BODY["size"]))
    )
    box = f'<box size="{_fmt(WSG_BODY["size"])}"/>'
    out.append(_shape("visual", (0, 0, body_depth / 2), (0, 0, 0), box, "wsg_dark"))
    out.append(_shape("collision", (0, 0, body_depth / 2), (0, 0, 0), box))
    out.append("  </link>\n")
    out.append(
        _fixed_joint("wsg_50_base_joint", "wsg_50_connector", "wsg_50_base", (0, 0, connector_len))
    )

    finger_size = WSG_FINGER["size"]
    half_open = WSG_FINGER["open_width"] / 2
    for side, sign in (("left", 1.0), ("right", -1.0)):
        centre_y = sign * (half_open + finger_size[1] / 2)
        out.append(f'  <link name="wsg_50_finger_{side}">\n')
        out.append(_inertial(WSG_FINGER["mass"], (0, 0, finger_size[2] / 2),
                             _box_inertia(WSG_FINGER["mass"], finger_size)))
        fbox = f'<box size="{_fmt(finger_size)}"/>'
        out.append(_shape("visual", (0, 0, finger_size[2] / 2), (0, 0, 0), fbox, "kuka_grey"))
        out.append(_shape("collision", (0, 0, finger_size[2] / 2), (0, 0, 0), fbox))
        out.append("  </link>\n")
        out.append(_fixed_joint(f"wsg_50_finger_{side}_joint", "wsg_50_base", f"wsg_50_finger_{side}",
                                (0, centre_y, front)))

    # Pad centres on the inner finger faces, and the tool centre point between them.
    pad_z = front + WSG_FINGER["pad_depth"]
    for side, sign in (("left", 1.0), ("right", -1.0)):
        out.append(f'  <link name="wsg_fingertip_{side}"/>\n')
        out.append(_fixed_joint(f"wsg_fingertip_{side}_joint", "wsg_50_base", f"wsg_fingertip_{side}",
                                (0, sign * half_open, pad_z), ee_rpy))
    out.append('  <link name="wsg_tcp"/>\n')
    out.append(_fixed_joint("wsg_tcp_joint", "wsg_50_base", "wsg_tcp", (0, 0, pad_z), ee_rpy))
    out.append("</robot>\n")
    return "".join(out)


def main() -> None:
    target = Path(__file__).with_name("iiwa7.urdf")
    target.write_text(build_urdf())


if __name__ == "__main__":
    main()
