"""The MuJoCo plant: the robot and the scene as an independent simulator, and the controller's model.

The plant is built from the same URDF as the planning model (``data/robots/iiwa7.urdf``: IIWA7 and the
WSG-50 gripper, whose fingers are rigid links at their URDF pose) with `mujoco.MjSpec`, placed at the
scene's robot base pose, plus the scene: tables, bins and the belt as static geometry (the belt as a
very heavy body on a slide joint moving at the belt velocity, as in the authors' Drake station), and
every box as a free body whose mass is the box catalogue's (`sydebo.scenes.box_body`). Each box has a
weld to the last link, off until a hold switches it on (`sydebo.sim.tracking`). A held box does not
collide with the robot. Contacts of the robot with itself are off (the collision spheres overlap at
the joints); robot-scene, box-scene and box-box contacts are on.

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
from ..errors import SydeboError
from ..robot import RobotModel, load_robot
from ..scenes import FALLBACK_BOX_DENSITY, box_body
from ..spatial import yaw_quaternion

FINGERTIPS = ("wsg_fingertip_left", "wsg_fingertip_right")
ROBOT_BIT, STATIC_BIT, BOX_BIT = 1, 2, 4
BELT_MASS = 5.35e10  # kg, the authors' station (notes §4.6)
HAND = "iiwa_link_7"  # the last link; the gripper is fused into it, held boxes are welded to it


class SimError(SydeboError):
    """A plan the simulator cannot run (no segments, a box the scene lacks, torque limits of the wrong size)."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulator and controller settings (defaults: the paper's, notes §7.4)."""

    timestep: float = setting("positive", default=1e-3)  # s: plant and controller rate (1 kHz)
    kp: float = setting("non_negative", default=100.0)
    kd: float = setting("non_negative", default=20.0)
    joint_damping: Literal["zero", "urdf"] = "zero"  # "zero": plant without the URDF damping; "urdf": kept and compensated
    torque_limits: tuple[float, ...] | None = setting("positive_entries", default=None)  # N m per joint; None: the URDF's
    integrator: Literal["euler", "implicitfast", "rk4"] = "euler"  # MuJoCo integrator
    reference_acceleration: Literal["dynamics", "spline"] = "dynamics"  # with feed-forward: plan torques or the spline
    contacts: bool = True
    joint_tolerance: float = setting("positive", default=0.05)  # rad: a segment is followed when its joint error stays below ...
    fingertip_tolerance: float = setting("positive", default=0.01)  # m: ... and its fingertip error below this, unsaturated
    box_density_fallback: float = setting("positive", default=FALLBACK_BOX_DENSITY)  # kg/m^3, boxes of no known size
    payload_model: bool = True  # the controller's model carries the held box (False: its weight is a disturbance)
    grasp_tolerance: float = setting("non_negative", default=0.01)  # m: a hold welds its box only this close to inside it

    def __post_init__(self):
        validate(self)


@dataclasses.dataclass
class SimModel:
    """A compiled MuJoCo model with the index bookkeeping `track` needs."""

    model: Any  # mujoco.MjModel
    robot: RobotModel
    qpos: np.ndarray  # qpos addresses of the 7 arm joints
    dofs: np.ndarray  # dof addresses of the 7 arm joints
    hand_body: int  # body the gripper is fused into (welds attach here)
    boxes: dict[str, dict[str, int]]  # name -> {"body", "qpos", "dof", "eq", "geom"}
    belt_qvel: int | None
    belt_speed: float
    base_position: np.ndarray
    base_yaw: float
    fingertip_sites: tuple[int, ...]
    tcp_site: int
    torque_limits: np.ndarray


def _robot_spec(robot: RobotModel, config: SimConfig):
    """The robot's `mujoco.MjSpec` from its URDF with the config's options (shared by plant and controller)."""
    import mujoco

    spec = mujoco.MjSpec.from_file(robot.urdf_path)
    spec.option.timestep = config.timestep
    spec.option.integrator = {"euler": mujoco.mjtIntegrator.mjINT_EULER,
                              "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                              "rk4": mujoco.mjtIntegrator.mjINT_RK4}[config.integrator]
    spec.option.gravity = robot.gravity.tolist()
    for joint in spec.joints:
        if config.joint_damping == "zero":
            joint.damping = [0.0, 0.0, 0.0]
        joint.armature = 0.0
        joint.frictionloss = 0.0
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = ROBOT_BIT, 0
    return spec


def _arm_indices(model, robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """qpos and dof addresses of the arm joints in a compiled model."""
    import mujoco

    arm = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name) for name in robot.joint_names]
    if min(arm) < 0:
        raise SimError(f"MuJoCo model lacks an arm joint of {robot.joint_names}")
    return model.jnt_qposadr[arm].astype(int), model.jnt_dofadr[arm].astype(int)


def build_model(scene=None, config: SimConfig = SimConfig(), robot: RobotModel | None = None) -> SimModel:
    """The MuJoCo plant for ``scene`` (a `sydebo.scenes.Scene`, or None for the robot alone)."""
    import mujoco

    robot = robot or load_robot("iiwa7")
    spec = _robot_spec(robot, config)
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
    belt_speed = 0.0
    if scene is not None:
        world = spec.worldbody

        def slab(body, name, centre, size, top, thickness, yaw, rgba):
            body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[size[0] / 2, size[1] / 2, thickness / 2],
                          pos=[centre[0], centre[1], top - thickness / 2], quat=yaw_quaternion(yaw), rgba=rgba,
                          contype=STATIC_BIT, conaffinity=ROBOT_BIT | BOX_BIT, friction=[1.0, 0.005, 0.0001])

        for table in scene.tables:
            slab(world, table.name, table.centre, table.size, table.top_z, table.thickness, table.yaw,
                 [0.6, 0.45, 0.3, 1])
        if scene.belt is not None:
            belt = scene.belt
            velocity = np.array(belt.velocity, dtype=float)
            belt_speed = float(np.linalg.norm(velocity))
            axis = velocity / belt_speed if belt_speed > 0 else np.array([0.0, 1.0, 0.0])
            body = world.add_body(name="belt", pos=[0, 0, 0])
            body.add_joint(name="belt_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=[0, 0, 0])
            slab(body, "belt_surface", belt.centre, belt.size, belt.top_z, belt.thickness, belt.yaw, [0.2, 0.2, 0.2, 1])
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
        for box in scene.boxes:
            body = world.add_body(name=box.name, pos=list(box.position), quat=yaw_quaternion(box.yaw))
            body.add_freejoint(name=f"{box.name}_free")
            body.add_geom(name=f"{box.name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in box.size],
                          mass=box_body(box.size, config.box_density_fallback).mass,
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
    for name, _ in [(b.name, b) for b in (scene.boxes if scene is not None else ())]:
        j = jid(f"{name}_free")
        boxes[name] = {"body": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name),
                       "qpos": int(model.jnt_qposadr[j]), "dof": int(model.jnt_dofadr[j]),
                       "eq": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"hold_{name}"),
                       "geom": mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{name}_geom")}
    belt_joint = jid("belt_slide") if scene is not None and scene.belt is not None else -1
    limits = robot.effort_limit.numpy() if config.torque_limits is None else np.asarray(config.torque_limits, float)
    if limits.shape != (robot.nq,) or np.any(limits <= 0):
        raise SimError(f"torque_limits must be {robot.nq} positive values, got {limits}")
    return SimModel(
        model=model, robot=robot, qpos=qpos, dofs=dofs,
        hand_body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, HAND), boxes=boxes,
        belt_qvel=int(model.jnt_dofadr[belt_joint]) if belt_joint >= 0 else None, belt_speed=belt_speed,
        base_position=base_position, base_yaw=base_yaw,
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
        spec = _robot_spec(robot, config)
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
