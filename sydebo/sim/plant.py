"""The MuJoCo plant: the robot and the scene as an independent simulator, and the controller's model.

The plant is built from the same URDF as the planning model (``data/robots/iiwa7.urdf``: IIWA7 and the
WSG-50 gripper, whose fingers are rigid links at their URDF pose) with `mujoco.MjSpec`, placed at the
scene's robot base pose, plus the scene: a floor at z = 0, tables, bins and the scene's obstacles as
static geometry, the belt as a body on a slide joint whose motion is prescribed (`SimModel.belt_travel`:
the simulation sets its position and velocity before every step), and every box as a free body whose
mass is the box catalogue's (`sydebo.scenes.box_body`). Each box has a weld to the last link, off until
a hold switches it on (`sydebo.sim.simulation`). A held box does not collide with the robot. Contacts
of the robot with itself are off (the collision spheres overlap at the joints); robot-scene, box-scene
and box-box contacts are on. Every geom has a name: the robot's ``<link>_collision_<k>`` (the URDF link
it belongs to, e.g. ``wsg_50_finger_left_collision_0``), the boxes' ``<box>_geom``, the tables',
obstacles' and bins' their scene names (``bin_0_wall_x+``), ``belt_surface`` and ``floor``.

**Disturbances** (`sydebo.sim.Disturbance`): the plant is the true world. Belt speed scale and delay
set the belt's prescribed motion; box offsets move the boxes' start poses against the scene's (an
offset that would make its box overlap another box, or leave its support, is scaled back along itself
until it does not: `start_boxes`); the mass scale multiplies every box's mass and inertia; the joint
damping is the disturbance's (the controller's model keeps `SimConfig.joint_damping`'s).

**Joint damping.** The URDF gives every joint viscous damping 0.5 N m s/rad, which MuJoCo applies and
the planning model (`sydebo.dynamics`) does not. By default (``joint_damping="zero"``) the plant's
damping is set to zero, so MuJoCo's free dynamics are the planning model's (tested: relative
difference of the accelerations ~1e-14 at random states). ``joint_damping="urdf"`` keeps the URDF
damping in the plant and in the controller's model, which compensates it (adds ``d * qd``), for a
plant that is less like the planner's. MuJoCo's Euler and implicitfast integrate that damping
implicitly (as if the joints had an extra inertia ``timestep * d``), so for them the controller's
model inverts the discrete step (MuJoCo's ``mjENBL_INVDISCRETE``): the damped plant then moves as the
undamped one (tested to 1e-9 rad).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import numpy as np

from ..config import setting, validate
from ..robot import RobotModel, load_robot
from ..scenes import FALLBACK_BOX_DENSITY, Box, OrientedBox, Scene, box_body
from ..spatial import yaw_quaternion
from .disturbance import Disturbance
from .errors import SimError

FINGERTIPS = ("wsg_fingertip_left", "wsg_fingertip_right")
ROBOT_BIT, STATIC_BIT, BOX_BIT = 1, 2, 4
# kg: enough that no box's reaction moves the belt noticeably within one step (its motion is reset to
# the prescribed one before every step). Not the authors' 5.35e10 kg (notes §4.6): MuJoCo scales its
# solver's tolerance by the mean diagonal inertia, and with that mass the solver stopped at once, with
# every box frozen (zero velocity) on the moving belt.
BELT_MASS = 100.0
HAND = "iiwa_link_7"  # the last link; the gripper is fused into it, held boxes are welded to it


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulator and controller settings (defaults: the paper's, notes §7.4)."""

    timestep: float = setting("positive", default=1e-3)  # s: plant and controller rate (1 kHz)
    kp: float = setting("non_negative", default=100.0)
    kd: float = setting("non_negative", default=20.0)
    joint_damping: Literal["zero", "urdf"] = "zero"  # "zero": no URDF damping; "urdf": in the controller's model,
    # compensated, and in the plant unless a `Disturbance` says otherwise
    torque_limits: tuple[float, ...] | None = setting("positive_entries", default=None)  # N m per joint; None: the URDF's
    integrator: Literal["euler", "implicitfast", "rk4"] = "euler"  # MuJoCo integrator
    reference_acceleration: Literal["dynamics", "spline"] = "dynamics"  # with feed-forward: plan torques or the spline
    contacts: bool = True
    joint_tolerance: float = setting("positive", default=0.05)  # rad: a segment is followed when its joint error stays below ...
    fingertip_tolerance: float = setting("positive", default=0.01)  # m: ... and its fingertip error below this, unsaturated
    box_density_fallback: float = setting("positive", default=FALLBACK_BOX_DENSITY)  # kg/m^3, boxes of no known size
    payload_model: bool = True  # the controller's model carries the held box (False: its weight is a disturbance)
    grasp_tolerance: float = setting("non_negative", default=0.01)  # m: a hold welds its box only this close to inside it
    # s: after a plan the world runs on (arm holding) before it is judged; a box dropped onto others in a bin
    # can rock for 2 s (a conveyor drop measured at 1.6 cm/s after 1 s, at rest after 3 s)
    settle_time: float = setting("non_negative", default=3.0)

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass
class SimModel:
    """A compiled MuJoCo model with the index bookkeeping the simulation needs, and the true world it
    was built for (the disturbance applied)."""

    model: Any  # mujoco.MjModel
    robot: RobotModel
    qpos: np.ndarray  # qpos addresses of the 7 arm joints
    dofs: np.ndarray  # dof addresses of the 7 arm joints
    hand_body: int  # body the gripper is fused into (welds attach here)
    boxes: dict[str, dict[str, int]]  # name -> {"body", "qpos", "dof", "eq", "geom"}
    belt_qpos: int | None  # the belt slide joint's qpos and dof addresses (None: no belt)
    belt_qvel: int | None
    belt_velocity: np.ndarray  # [3] m/s world velocity of the belt once it runs (the disturbance's scale applied)
    belt_delay: float  # s: the belt stands still until then
    belt_boxes: tuple[str, ...]  # the boxes that start on the belt
    start_boxes: dict[str, Box]  # the boxes as they really start (the scene's, moved by the applied offsets)
    box_offsets: dict[str, tuple[float, float, float]]  # (dx, dy, dyaw) applied per box, after clipping
    robot_geoms: np.ndarray  # bool per geom: part of the robot
    obstacle_geoms: np.ndarray  # bool per geom: one of the scene's obstacles
    disturbance: Disturbance
    base_position: np.ndarray
    base_yaw: float
    fingertip_sites: tuple[int, ...]
    tcp_site: int
    torque_limits: np.ndarray

    def belt_travel(self, t: float) -> tuple[float, float]:
        """How far (m, along its direction) the belt has run at time ``t`` and its speed (m/s) then."""
        speed = float(np.linalg.norm(self.belt_velocity))
        running = max(0.0, t - self.belt_delay)
        return speed * running, speed if t >= self.belt_delay else 0.0

    def free_box_position(self, name: str, t: float) -> np.ndarray:
        """Where box ``name``'s centre is at ``t`` if nothing touches it: its true start, carried by the
        belt if it starts on it."""
        position = np.array(self.start_boxes[name].position, dtype=float)
        if name in self.belt_boxes:
            speed = np.linalg.norm(self.belt_velocity)
            if speed > 0:
                position += self.belt_velocity / speed * self.belt_travel(t)[0]
        return position

    def geom_name(self, geom: int) -> str:
        import mujoco

        return mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_GEOM, geom)


def box_geom_name(box: str) -> str:
    """The plant's name of a box's geom."""
    return f"{box}_geom"


def _robot_spec(robot: RobotModel, config: SimConfig, joint_damping: str):
    """The robot's `mujoco.MjSpec` from its URDF with the config's options (shared by plant and
    controller), ``joint_damping`` ``"zero"`` or ``"urdf"``, its geoms named after their links."""
    import mujoco

    spec = mujoco.MjSpec.from_file(robot.urdf_path)
    spec.option.timestep = config.timestep
    spec.option.integrator = {"euler": mujoco.mjtIntegrator.mjINT_EULER,
                              "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                              "rk4": mujoco.mjtIntegrator.mjINT_RK4}[config.integrator]
    spec.option.gravity = robot.gravity.tolist()
    for joint in spec.joints:
        if joint_damping == "zero":
            joint.damping = [0.0, 0.0, 0.0]
        joint.armature = 0.0
        joint.frictionloss = 0.0
    for body in spec.bodies:
        for k, geom in enumerate(body.geoms):
            geom.name = f"{body.name}_collision_{k}"
            geom.contype, geom.conaffinity = ROBOT_BIT, 0
    return spec


def start_boxes(scene: Scene, disturbance: Disturbance) -> tuple[dict[str, Box], dict[str, tuple[float, float, float]]]:
    """The boxes as they start in the true world, and the offsets applied. Boxes are placed in scene
    order, each with its offset (dx, dy, dyaw) scaled back along itself (bisection) just enough that
    it overlaps no box placed before it nor any box still to come at its scene pose, and its centre
    stays over its support; so no box starts interpenetrating another or off its table or belt."""
    placed = {box.name: box for box in scene.boxes}
    applied = {}
    for box in scene.boxes:
        offset = np.array(disturbance.box_offsets.get(box.name, (0.0, 0.0, 0.0)))
        if not offset.any():
            continue
        support = scene.support_of(box)

        def moved(fraction: float) -> Box:
            dx, dy, dyaw = fraction * offset
            x, y, z = box.position
            return dataclasses.replace(box, position=(x + dx, y + dy, z), yaw=box.yaw + dyaw)

        def clear(candidate: Box) -> bool:
            solid = candidate.solid()
            return support.contains_xy(candidate.position[:2]) and not any(
                solid.overlaps(other.solid()) for name, other in placed.items() if name != box.name)

        fraction = 1.0
        if not clear(moved(1.0)):
            low, high = 0.0, 1.0  # the scene's pose (fraction 0) is clear
            for _ in range(30):
                middle = (low + high) / 2
                low, high = (middle, high) if clear(moved(middle)) else (low, middle)
            fraction = low
        placed[box.name] = moved(fraction)
        applied[box.name] = tuple(float(v) for v in fraction * offset)
    return placed, applied


def _arm_indices(model, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """qpos and dof addresses of the arm joints in a compiled model."""
    import mujoco

    arm = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in robot.joint_names]
    if min(arm) < 0:
        raise SimError(f"MuJoCo model lacks an arm joint of {robot.joint_names}")
    return model.jnt_qposadr[arm].astype(int), model.jnt_dofadr[arm].astype(int)


def build_model(scene=None, config: SimConfig = SimConfig(), robot: RobotModel | None = None,
                disturbance: Disturbance | None = None) -> SimModel:
    """The MuJoCo plant for ``scene`` (a `sydebo.scenes.Scene`, or None for the robot alone) in the
    world ``disturbance`` describes (None: the scene as it is, joint damping as ``config`` says)."""
    import mujoco

    robot = robot or load_robot("iiwa7")
    if disturbance is None:
        disturbance = Disturbance(joint_damping=config.joint_damping)
    if scene is not None:
        disturbance.check_scene(scene)
    spec = _robot_spec(robot, config, disturbance.joint_damping)
    if not config.contacts:
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    base = spec.body("iiwa_link_0")
    base_position = np.zeros(3) if scene is None else np.array(scene.robot.position, dtype=float)
    base_yaw = 0.0 if scene is None else float(scene.robot.yaw)
    base.pos = base_position.tolist()
    base.quat = yaw_quaternion(base_yaw)
    for name in (*FINGERTIPS, robot.tcp_frame):
        spec.body(name).add_site(name=name, pos=[0, 0, 0])

    boxes: dict[str, dict[str, int]] = {}
    belt_velocity, belt_boxes = np.zeros(3), ()
    starts, applied = start_boxes(scene, disturbance) if scene is not None else ({}, {})
    if scene is not None:
        world = spec.worldbody
        world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 1], rgba=[0.8, 0.8, 0.8, 1],
                       contype=STATIC_BIT, conaffinity=ROBOT_BIT | BOX_BIT)

        def static_box(body, name, solid: OrientedBox, rgba):
            body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in solid.size],
                          pos=list(solid.centre), quat=yaw_quaternion(solid.yaw), rgba=rgba,
                          contype=STATIC_BIT, conaffinity=ROBOT_BIT | BOX_BIT, friction=[1.0, 0.005, 0.0001])

        for table in scene.tables:
            static_box(world, table.name, table.solid(), [0.6, 0.45, 0.3, 1])
        for obstacle in scene.obstacles:
            static_box(world, obstacle.name, obstacle.solid(), [0.65, 0.65, 0.65, 1])
        if scene.belt is not None:
            belt = scene.belt
            belt_velocity = disturbance.belt_speed_scale * np.array(belt.velocity, dtype=float)
            belt_boxes = tuple(box.name for box in scene.boxes if scene.support_of(box) is belt)
            speed = float(np.linalg.norm(belt.velocity))
            axis = np.array(belt.velocity, dtype=float) / speed if speed > 0 else np.array([0.0, 1.0, 0.0])
            body = world.add_body(name="belt", pos=[0, 0, 0])
            body.add_joint(name="belt_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=[0, 0, 0])
            static_box(body, "belt_surface", belt.solid(), [0.2, 0.2, 0.2, 1])
            body.mass = BELT_MASS
            body.inertia = [BELT_MASS] * 3
            body.explicitinertial = True
        for bin_ in scene.bins:
            body = world.add_body(name=bin_.name, pos=[bin_.centre[0], bin_.centre[1], bin_.bottom_z],
                                  quat=yaw_quaternion(bin_.yaw))
            for part, solid in bin_.parts().items():
                body.add_geom(name=f"{bin_.name}_{part}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in solid.size],
                              pos=list(solid.centre), rgba=[0.5, 0.5, 0.55, 1], contype=STATIC_BIT,
                              conaffinity=ROBOT_BIT | BOX_BIT)
        for box in starts.values():
            body = world.add_body(name=box.name, pos=list(box.position), quat=yaw_quaternion(box.yaw))
            body.add_freejoint(name=f"{box.name}_free")
            body.add_geom(name=box_geom_name(box.name), type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in box.size],
                          mass=box_body(box.size, config.box_density_fallback).mass * disturbance.box_mass_scale,
                          rgba=[0.8, 0.1, 0.1, 1] if box.colour == "red" else [0.1, 0.1, 0.1, 1],
                          contype=BOX_BIT, conaffinity=ROBOT_BIT | STATIC_BIT | BOX_BIT, friction=[1.0, 0.005, 0.0001])
            eq = spec.add_equality(name=f"hold_{box.name}", type=mujoco.mjtEq.mjEQ_WELD,
                                   objtype=mujoco.mjtObj.mjOBJ_BODY, name1=box.name, name2=HAND)
            eq.active = False
            eq.solref = [2 * config.timestep, 1.0]  # as stiff as the step allows: a firm grasp
            eq.solimp = [0.99, 0.999, 0.001, 0.5, 2.0]
    model = spec.compile()

    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    qpos, dofs = _arm_indices(model, robot)
    for name in starts:
        j = jid(f"{name}_free")
        boxes[name] = {"body": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name),
                       "qpos": int(model.jnt_qposadr[j]), "dof": int(model.jnt_dofadr[j]),
                       "eq": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"hold_{name}"),
                       "geom": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, box_geom_name(name))}
    belt_joint = jid("belt_slide") if scene is not None and scene.belt is not None else -1
    obstacle_geoms = np.zeros(model.ngeom, dtype=bool)
    for obstacle in scene.obstacles if scene is not None else ():
        obstacle_geoms[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, obstacle.name)] = True
    limits = robot.effort_limit.numpy() if config.torque_limits is None else np.asarray(config.torque_limits, float)
    if limits.shape != (robot.nq,) or np.any(limits <= 0):
        raise SimError(f"torque_limits must be {robot.nq} positive values, got {limits}")
    return SimModel(
        model=model, robot=robot, qpos=qpos, dofs=dofs,
        hand_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND), boxes=boxes,
        belt_qpos=int(model.jnt_qposadr[belt_joint]) if belt_joint >= 0 else None,
        belt_qvel=int(model.jnt_dofadr[belt_joint]) if belt_joint >= 0 else None,
        belt_velocity=belt_velocity, belt_delay=disturbance.belt_delay, belt_boxes=belt_boxes,
        start_boxes=starts, box_offsets=applied, robot_geoms=(model.geom_contype & ROBOT_BIT) > 0,
        obstacle_geoms=obstacle_geoms,
        disturbance=disturbance, base_position=base_position, base_yaw=base_yaw,
        fingertip_sites=tuple(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in FINGERTIPS),
        tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, robot.tcp_frame),
        torque_limits=limits)


class ControllerModel:
    """The controller's model for inverse dynamics: the arm and gripper from the same URDF (no scene,
    no contacts, the plant's joint damping) plus a payload body fixed to the last link. `hold` gives
    the payload a held box's mass, inertia and pose in the hand, `release` sets its mass to zero, so
    ``inverse_dynamics`` is M(q) qdd + b(q, qd) of the arm with whatever it carries."""

    def __init__(self, config: SimConfig = SimConfig(), robot: RobotModel | None = None):
        import mujoco

        robot = robot or load_robot("iiwa7")
        spec = _robot_spec(robot, config, config.joint_damping)
        spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
        spec.compiler.fusestatic = False  # keep the payload a body of its own
        if config.integrator != "rk4":  # invert the plant's step, whose joint damping is implicit
            spec.option.enableflags |= mujoco.mjtEnableBit.mjENBL_INVDISCRETE
        # compiled with placeholder inertial values (a massless moving body is refused), emptied below;
        # an inertial frame off the body frame, or MuJoCo marks it "sameframe" and ignores later ipos/iquat
        spec.body(HAND).add_body(name="payload", mass=1.0, inertia=[1.0, 1.0, 1.0], ipos=[0.1, 0.0, 0.0],
                                 iquat=[0.5, 0.5, 0.5, 0.5], explicitinertial=True)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.qpos, self.dofs = _arm_indices(self.model, robot)
        self.payload = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "payload")
        self.release()

    def hold(self, mass: float, inertia, ipos, iquat, pos, quat) -> None:
        """Carry a body of ``mass`` (kg) and principal ``inertia`` (kg m^2) whose inertial frame is at
        ``ipos, iquat`` in its own frame, itself at ``pos, quat`` (w, x, y, z) in the last link's frame."""
        m, b = self.model, self.payload
        m.body_mass[b], m.body_inertia[b] = mass, inertia
        m.body_ipos[b], m.body_iquat[b], m.body_pos[b], m.body_quat[b] = ipos, iquat, pos, quat

    def release(self) -> None:
        self.hold(0.0, np.zeros(3), np.zeros(3), [1.0, 0.0, 0.0, 0.0], np.zeros(3), [1.0, 0.0, 0.0, 0.0])

    def inverse_dynamics(self, q: np.ndarray, qd: np.ndarray, qdd: np.ndarray) -> np.ndarray:
        """Joint torques for accelerations ``qdd`` at ``(q, qd)``, compensating the joint damping if the
        model has it (MuJoCo's ``qfrc_inverse``)."""
        import mujoco

        d = self.data
        d.qpos[self.qpos], d.qvel[self.dofs], d.qacc[self.dofs] = q, qd, qdd
        mujoco.mj_inverse(self.model, d)
        return d.qfrc_inverse[self.dofs].copy()


def outside_box(model, data, box: dict[str, int], site: int) -> float:
    """How far (m) the site lies outside the box's geometry (0 inside)."""
    geom = box["geom"]
    local = data.geom_xmat[geom].reshape(3, 3).T @ (data.site_xpos[site] - data.geom_xpos[geom])
    return float(np.linalg.norm(np.maximum(np.abs(local) - model.geom_size[geom], 0.0)))


def relative_pose(data, body: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion (w, x, y, z) of ``body`` in ``frame``'s (another body's) frame, now."""
    import mujoco

    frame_inv = np.empty(4)
    mujoco.mju_negQuat(frame_inv, data.xquat[frame])
    position, quat = np.empty(3), np.empty(4)
    mujoco.mju_rotVecQuat(position, data.xpos[body] - data.xpos[frame], frame_inv)
    mujoco.mju_mulQuat(quat, frame_inv, data.xquat[body])
    return position, quat


def weld_here(model, data, eq: int, body1: int, body2: int) -> None:
    """Set a weld's relative pose to the bodies' current one, so switching it on moves nothing.

    MuJoCo's weld ``eq_data`` = anchor (3, in body2's frame), relpose position (3) and quaternion (4)
    of body2 in body1's frame, torquescale (1)."""
    model.eq_data[eq, 0:3] = 0.0
    model.eq_data[eq, 3:6], model.eq_data[eq, 6:10] = relative_pose(data, body2, body1)
    model.eq_data[eq, 10] = 1.0


def free_acceleration(sim: SimModel, q, qd, tau) -> np.ndarray:
    """MuJoCo's joint accelerations of the arm under torques ``tau`` (build ``sim`` with contacts=False
    for comparing the plant with `sydebo.dynamics.forward_dynamics`). Batched over leading rows."""
    import mujoco

    q, qd, tau = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (q, qd, tau))
    data = mujoco.MjData(sim.model)
    out = np.empty_like(q)
    for i in range(q.shape[0]):
        data.qpos[sim.qpos], data.qvel[:] = q[i], 0.0
        data.qvel[sim.dofs] = qd[i]
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[sim.dofs] = tau[i]
        mujoco.mj_forward(sim.model, data)
        out[i] = data.qacc[sim.dofs]
    return out
