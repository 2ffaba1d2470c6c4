"""Tracking: a plan executed on an independent simulator (MuJoCo) at 1 kHz.

The plant is built from the same URDF as the planning model (``data/robots/iiwa7.urdf``: IIWA7 and the
WSG-50 gripper, whose fingers are rigid links at their URDF pose, a payload as in the planner) with
`mujoco.MjSpec`, placed at the scene's robot base pose, plus the scene: tables, bins and the belt as
static geometry (the belt as a very heavy body on a slide joint moving at the belt velocity, as in the
authors' Drake station), and every box as a free body. A held box is welded to the last link for the
segments whose ``held_object`` names it (and through a wait between two segments that both hold it):
the weld is switched on at the pose the box has when the hold starts -- only if the gripper's centre
(``wsg_tcp``) is then inside the box, within ``grasp_tolerance``; otherwise the segment is reported as
not grasped and nothing is welded -- and off when it ends, so a thrown box flies off with the hand's
velocity. A held box does not collide with the robot. Contacts of the robot with itself are off (the
planner's collision spheres overlap at the joints); robot-scene, box-scene and box-box contacts are on.
Each 1 ms step is one `mujoco.mj_step` with the controller's torque held over it (so ``"rk4"`` is
really RK4).

**Controller** (the paper's, notes §7.4): joint-level PD in inverse-dynamics form at every 1 ms step,
``tau = M(q) (qdd_ref + kp (q_ref - q) + kd (qd_ref - qd)) + b(q, qd)`` with kp = 100, kd = 20, where
M and b come from the controller's own MuJoCo model (`ControllerModel`: the same URDF without the
scene) **plus the held box**: while a box is welded, the controller's model carries a payload body
with the box's mass, inertia and pose in the hand (``SimConfig.payload_model``; False leaves it out,
so the box's weight is a disturbance the PD rejects only in part). The plan's torques do not include
the box (the planner optimises hold segments as free arm motion), so the feed-forward enters as an
acceleration: ``feedforward=True`` takes qdd_ref from the plan's torques, the acceleration the
planning model (`sydebo.dynamics.forward_dynamics`) gives them at the reference state
(``SimConfig.reference_acceleration = "spline"`` takes the interpolant's second derivative instead);
``feedforward=False`` is PD only (qdd_ref = 0, gravity, Coriolis and the payload still compensated).
The reference q_ref, qd_ref is the cubic Hermite interpolant of the plan's knots. Torques are clipped
at the URDF effort limits; a segment that needs more is reported (per segment: ``saturated_fraction``,
``max_torque_ratio``, ``followed``, ``reason``).

**Joint damping.** The URDF gives every joint viscous damping 0.5 N m s/rad, which MuJoCo applies and
the planning model (`sydebo.dynamics`) does not. By default (``joint_damping="zero"``) the plant's
damping is set to zero, so MuJoCo's free dynamics are the planning model's (tested: relative
difference of the accelerations ~1e-14 at random states). ``joint_damping="urdf"`` keeps the URDF
damping in the plant and in the controller's model, which compensates it (adds ``d * qd``), for a
plant that is less like the planner's. MuJoCo's Euler and implicitfast integrate that damping
implicitly (as if the joints had an extra inertia ``timestep * d``), so for them the controller's
model inverts the discrete step (MuJoCo's ``mjENBL_INVDISCRETE``): the damped plant then moves as the
undamped one (tested to 1e-9 rad).

Errors are commanded minus simulated: joint errors, and fingertip (Cartesian) errors, the distance
between commanded and simulated position of each WSG fingertip frame (``wsg_fingertip_left/right``),
the larger of the two at each step.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import pandas as pd
import torch

from .contact import FALLBACK_BOX_DENSITY, box_model
from .robot import RobotModel, load_robot
from .trajectory import RunData, as_rundata

FINGERTIPS = ("wsg_fingertip_left", "wsg_fingertip_right")
TCP = "wsg_tcp"  # between the fingertips: a hold grasps its box when this point lies inside it
ROBOT_BIT, STATIC_BIT, BOX_BIT = 1, 2, 4
BELT_MASS = 5.35e10  # kg, the authors' station (notes §4.6)
HAND = "iiwa_link_7"  # the last link; the gripper is fused into it, held boxes are welded to it


class SimError(ValueError):
    """A plan or configuration the simulator cannot run (no segments, unknown scene, bad option)."""


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """Simulator and controller settings (defaults: the paper's, notes §7.4)."""

    timestep: float = 1e-3  # s: plant and controller rate (1 kHz)
    kp: float = 100.0
    kd: float = 20.0
    joint_damping: str = "zero"  # "zero": plant without the URDF damping; "urdf": kept and compensated
    torque_limits: Sequence[float] | None = None  # N m per joint; None: the URDF effort limits
    integrator: str = "euler"  # MuJoCo integrator: "euler", "implicitfast" or "rk4"
    reference_acceleration: str = "dynamics"  # with feed-forward: "dynamics" (plan torques) or "spline"
    contacts: bool = True
    joint_tolerance: float = 0.05  # rad: a segment is followed when its joint error stays below ...
    fingertip_tolerance: float = 0.01  # m: ... and its fingertip error below this, without saturation
    box_density_fallback: float = FALLBACK_BOX_DENSITY  # kg/m^3 for boxes whose size matches none of the notes' boxes
    payload_model: bool = True  # the controller's model carries the held box (False: its weight is a disturbance)
    grasp_tolerance: float = 0.01  # m: a hold welds its box only if the gripper's centre is this close to inside it

    def __post_init__(self):
        if self.joint_damping not in ("zero", "urdf"):
            raise SimError(f"joint_damping must be 'zero' or 'urdf', got {self.joint_damping!r}")
        if self.integrator not in ("euler", "implicitfast", "rk4"):
            raise SimError(f"integrator must be 'euler', 'implicitfast' or 'rk4', got {self.integrator!r}")
        if self.reference_acceleration not in ("dynamics", "spline"):
            raise SimError(f"reference_acceleration must be 'dynamics' or 'spline', got {self.reference_acceleration!r}")
        if not self.timestep > 0:
            raise SimError("timestep must be positive")


# ------------------------------------------------------------------------------------------------
# Model
# ------------------------------------------------------------------------------------------------
def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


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
    base.quat = _yaw_quat(base_yaw)
    for name in (*FINGERTIPS, TCP):
        spec.body(name).add_site(name=name, pos=[0, 0, 0])

    boxes: dict[str, dict[str, int]] = {}
    belt_speed = 0.0
    if scene is not None:
        world = spec.worldbody

        def slab(body, name, centre, size, top, thickness, yaw, rgba):
            body.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX,
                          size=[size[0] / 2, size[1] / 2, thickness / 2],
                          pos=[centre[0], centre[1], top - thickness / 2], quat=_yaw_quat(yaw), rgba=rgba,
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
                                  quat=_yaw_quat(bin_.yaw))
            for part, solid in bin_.parts().items():
                body.add_geom(name=f"{bin_.name}_{part}", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in solid.size],
                              pos=list(solid.centre), rgba=[0.5, 0.5, 0.55, 1], contype=STATIC_BIT,
                              conaffinity=ROBOT_BIT | BOX_BIT)
        for box in scene.boxes:
            body = world.add_body(name=box.name, pos=list(box.position), quat=_yaw_quat(box.yaw))
            body.add_freejoint(name=f"{box.name}_free")
            body.add_geom(name=f"{box.name}_geom", type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2 for s in box.size],
                          mass=box_model(box.size, config.box_density_fallback).mass,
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
        tcp_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, TCP),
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


# ------------------------------------------------------------------------------------------------
# Reference
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class Reference:
    """The commanded trajectory sampled at the simulator's steps."""

    t: np.ndarray  # [K]
    q: np.ndarray  # [K, 7]
    qd: np.ndarray
    qdd_dynamics: np.ndarray  # from the plan's torques (planning model, with the payloads it planned with)
    qdd_spline: np.ndarray  # second derivative of the interpolant
    tau: np.ndarray  # [K, 7] the plan's torque at that time (zero-order hold)
    segment: np.ndarray  # [K] index of the segment
    waiting: np.ndarray  # [K] bool: between segments (hold the last state)


def _planning_payloads(run: RunData, robot: RobotModel) -> list[tuple[float, float, RobotModel]]:
    """(t_start, t_end, model) of every piece the planner optimised with a held box merged into the arm
    (``info["pieces"][i]["payload"]``, `sydebo.planner`): its torques carry the box's weight."""
    from .robot import with_payload

    found = []
    for segment in run.segments:
        knot = 0
        for piece in segment.info.get("pieces", []):
            spec = piece.get("payload")
            if spec:
                model = with_payload(robot, spec["frame"], np.array(spec["pose"]), spec["mass"], spec["inertia"])
                found.append((float(segment.t[knot]), float(segment.t[knot + piece["N"]]), model))
            knot += piece["N"]
    return found


def reference(run: RunData, timestep: float, robot: RobotModel) -> Reference:
    from .dynamics import forward_dynamics, gravity_torques

    series = run.concatenated()
    knots = series["t"]
    count = int(math.floor((knots[-1] - knots[0]) / timestep + 1e-9)) + 1
    t = knots[0] + timestep * np.arange(count)
    k = np.clip(np.searchsorted(knots, t, side="right") - 1, 0, knots.size - 2)
    h = (knots[k + 1] - knots[k])[:, None]
    s = ((t - knots[k]) / h[:, 0])[:, None]
    q0, q1, v0, v1 = series["q"][k], series["q"][k + 1], series["qd"][k], series["qd"][k + 1]
    h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
    q = h00 * q0 + h10 * h * v0 + h01 * q1 + h11 * h * v1
    qd = ((6 * s**2 - 6 * s) * q0 + (3 * s**2 - 4 * s + 1) * h * v0 + (-6 * s**2 + 6 * s) * q1
          + (3 * s**2 - 2 * s) * h * v1) / h
    qdd = ((12 * s - 6) * q0 + (6 * s - 4) * h * v0 + (-12 * s + 6) * q1 + (6 * s - 2) * h * v1) / h**2
    # An interval belongs to the segment of its end knot (the first knot of a segment that starts where
    # the previous one ended is dropped by `concatenated`); an interval that ends on a segment's own
    # first knot lies between two segments: a wait, in which the last state is held.
    starts = np.array([s.t_start for s in run.segments])
    after = series["segment"][k + 1]
    waiting = (series["segment"][k] != after) & (knots[k + 1] == starts[after])
    segment = np.where(waiting, series["segment"][k], after)
    tau = series["tau"][k].copy()
    if np.any(waiting):
        tau[waiting] = gravity_torques(robot, torch.from_numpy(q[waiting])).numpy()
    qdd_dyn = forward_dynamics(robot, torch.from_numpy(q), torch.from_numpy(qd), torch.from_numpy(tau)).numpy()
    for start, end, model in _planning_payloads(run, robot):  # carried boxes were part of the planning model
        inside = np.flatnonzero((t >= start) & (t < end) & ~waiting)
        if inside.size:
            qdd_dyn[inside] = forward_dynamics(model, torch.from_numpy(q[inside]), torch.from_numpy(qd[inside]),
                                               torch.from_numpy(tau[inside])).numpy()
    qdd_dyn[waiting] = qdd[waiting]
    return Reference(t=t, q=q, qd=qd, qdd_dynamics=qdd_dyn, qdd_spline=qdd, tau=tau, segment=segment, waiting=waiting)


# ------------------------------------------------------------------------------------------------
# Tracking
# ------------------------------------------------------------------------------------------------
@dataclasses.dataclass
class TrackingReport:
    """What `track` measured. Errors are commanded minus simulated; lengths in metres, angles in rad.

    ``segments``: one row per plan segment with ``joint_error_max``, ``joint_error_rms``,
    ``fingertip_error_mean``, ``fingertip_error_max``, ``max_torque_ratio`` (peak |tau| over its
    limit, before clipping), ``saturated_fraction`` (share of steps with a clipped joint) and
    ``followed`` (no clipping, errors within the config's tolerances) with the ``reason`` when not.
    The time series (one row per simulator step) are kept for plots.
    """

    feedforward: bool
    fingertip_error_mean: float
    fingertip_error_max: float
    joint_error_max: float
    segments: pd.DataFrame
    t: np.ndarray
    q_ref: np.ndarray
    q: np.ndarray
    tau: np.ndarray  # applied (after clipping)
    fingertip_ref: np.ndarray  # [K, 2, 3] world positions, commanded
    fingertip: np.ndarray  # [K, 2, 3] simulated (MuJoCo sites)
    box_positions: dict[str, np.ndarray]  # name -> [K, 3] simulated box centres
    config: SimConfig

    @property
    def followed(self) -> bool:
        return bool(self.segments["followed"].all())

    def summary(self) -> dict[str, float]:
        return {"feedforward": self.feedforward, "fingertip_error_mean": self.fingertip_error_mean,
                "fingertip_error_max": self.fingertip_error_max, "joint_error_max": self.joint_error_max,
                "segments_not_followed": int((~self.segments["followed"]).sum())}


def _resolve_scene(run: RunData, scene):
    from .scenes import Scene, load_scene, scene_from_dict

    if scene is False:
        return None
    if isinstance(scene, Scene):
        return scene
    if scene is not None:
        return load_scene(scene)
    if run.scene_data is not None:
        return scene_from_dict(run.scene_data)
    if run.scene:
        return load_scene(run.scene)
    return None


def _world_from_base(sim: SimModel, points: np.ndarray) -> np.ndarray:
    c, s = math.cos(sim.base_yaw), math.sin(sim.base_yaw)
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return points @ rotation.T + sim.base_position


def track(plan_or_rundata: Any, feedforward: bool = True, scene=None, config: SimConfig = SimConfig()) -> TrackingReport:
    """Execute a plan (`RunData` or the planner's ``Plan``) on the MuJoCo plant; see the module docstring.

    ``scene``: a `Scene`, a scene name or path, None (the run's own scene if it names one, else the
    robot alone) or False (the robot alone, whatever the run says).
    """
    import mujoco

    from .kinematics import frame_pose

    run = as_rundata(plan_or_rundata)
    if not run.segments:
        raise SimError("the plan has no segments to track")
    scene_obj = _resolve_scene(run, scene)
    sim = build_model(scene_obj, config)
    model, robot = sim.model, sim.robot
    for segment in run.segments:
        if segment.held_object is not None and segment.held_object not in sim.boxes and scene_obj is not None:
            raise SimError(f"segment {segment.action!r} holds {segment.held_object!r}, which the scene lacks")
    ref = reference(run, config.timestep, robot)
    qdd_ff = (ref.qdd_dynamics if config.reference_acceleration == "dynamics" else ref.qdd_spline) if feedforward \
        else np.zeros_like(ref.q)

    data = mujoco.MjData(model)
    data.qpos[sim.qpos] = ref.q[0]
    data.qvel[sim.dofs] = ref.qd[0]
    if sim.belt_qvel is not None:
        data.qvel[sim.belt_qvel] = sim.belt_speed
    mujoco.mj_forward(model, data)

    count = ref.t.size
    q_log, tau_log = np.empty((count, 7)), np.empty((count, 7))
    tips = np.empty((count, 2, 3))
    box_log = {name: np.empty((count, 3)) for name in sim.boxes}
    raw_ratio = np.empty(count)
    saturated = np.zeros(count, dtype=bool)
    controller = ControllerModel(config, robot)
    limits = sim.torque_limits
    held_at = _held_objects(run, ref) if sim.boxes else [None] * count
    held_now: str | None = None  # the box the plan holds now ...
    welded: str | None = None  # ... and the box the gripper really holds (None when the grasp missed it)
    missed: dict[int, str] = {}  # segment -> why its box was not grasped
    for i in range(count):
        mujoco.mj_kinematics(model, data)  # poses at the current state (mj_step leaves the previous ones)
        held = held_at[i]
        if held != held_now:
            if welded is not None:
                box = sim.boxes[welded]
                data.eq_active[box["eq"]] = 0
                model.geom_conaffinity[box["geom"]] = ROBOT_BIT | STATIC_BIT | BOX_BIT
                controller.release()
                welded = None
            if held is not None:
                box = sim.boxes[held]
                outside = _outside_box(model, data, box, sim.tcp_site)
                if outside > config.grasp_tolerance:
                    missed.setdefault(int(ref.segment[i]), f"{held} not grasped: the gripper's centre is {outside:.3g} m "
                                                          f"outside it when the hold starts")
                else:
                    _weld_here(model, data, box["eq"], box["body"], sim.hand_body)
                    data.eq_active[box["eq"]] = 1
                    model.geom_conaffinity[box["geom"]] = STATIC_BIT | BOX_BIT
                    if config.payload_model:
                        b = box["body"]
                        controller.hold(model.body_mass[b], model.body_inertia[b], model.body_ipos[b],
                                        model.body_iquat[b], *_relative_pose(data, b, sim.hand_body))
                    welded = held
            held_now = held
        q, qd = data.qpos[sim.qpos], data.qvel[sim.dofs]
        q_log[i] = q
        tips[i] = data.site_xpos[list(sim.fingertip_sites)]
        for name, box in sim.boxes.items():
            box_log[name][i] = data.qpos[box["qpos"]: box["qpos"] + 3]
        tau = controller.inverse_dynamics(q, qd, qdd_ff[i] + config.kp * (ref.q[i] - q) + config.kd * (ref.qd[i] - qd))
        raw_ratio[i] = float(np.max(np.abs(tau) / limits))
        clipped = np.clip(tau, -limits, limits)
        saturated[i] = raw_ratio[i] > 1.0
        tau_log[i] = clipped
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[sim.dofs] = clipped
        mujoco.mj_step(model, data)  # the whole step (mj_step1/mj_step2 would fall back to Euler for RK4)

    with torch.no_grad():
        q_ref_t = torch.from_numpy(ref.q)
        tips_ref = np.stack([frame_pose(robot, q_ref_t, name)[:, :3, 3].numpy() for name in FINGERTIPS], 1)
    tips_ref = _world_from_base(sim, tips_ref)
    tip_error = np.linalg.norm(tips_ref - tips, axis=2).max(axis=1)
    joint_error = np.abs(ref.q - q_log)

    rows = []
    for index, segment in enumerate(run.segments):
        mask = ref.segment == index
        if not mask.any():
            continue
        je, te = joint_error[mask], tip_error[mask]
        sat = float(saturated[mask].mean())
        reasons = [missed[index]] if index in missed else []
        if sat > 0:
            reasons.append(f"torque over the limit on {sat:.0%} of steps (peak {raw_ratio[mask].max():.2f}x)")
        if je.max() > config.joint_tolerance:
            reasons.append(f"joint error {je.max():.3g} rad > {config.joint_tolerance}")
        if te.max() > config.fingertip_tolerance:
            reasons.append(f"fingertip error {te.max():.3g} m > {config.fingertip_tolerance}")
        rows.append({"segment": index, "action": segment.action, "t_start": segment.t_start, "t_end": segment.t_end,
                     "steps": int(mask.sum()), "joint_error_max": float(je.max()),
                     "joint_error_rms": float(np.sqrt(np.mean(je**2))), "fingertip_error_mean": float(te.mean()),
                     "fingertip_error_max": float(te.max()), "max_torque_ratio": float(raw_ratio[mask].max()),
                     "saturated_fraction": sat, "followed": not reasons, "reason": "; ".join(reasons)})
    return TrackingReport(
        feedforward=bool(feedforward), fingertip_error_mean=float(tip_error.mean()),
        fingertip_error_max=float(tip_error.max()), joint_error_max=float(joint_error.max()),
        segments=pd.DataFrame(rows), t=ref.t, q_ref=ref.q, q=q_log, tau=tau_log, fingertip_ref=tips_ref,
        fingertip=tips, box_positions=box_log, config=config)


def _held_objects(run: RunData, ref: Reference) -> list[str | None]:
    """The box the plan holds at each step: its segment's ``held_object``; in a wait between two
    segments, the box both of them hold (None otherwise)."""
    held = [s.held_object for s in run.segments]
    out = []
    for segment, waiting in zip(ref.segment.tolist(), ref.waiting.tolist()):
        box = held[segment]
        if waiting and (segment + 1 >= len(held) or held[segment + 1] != box):
            box = None
        out.append(box)
    return out


def _outside_box(model, data, box: dict[str, int], site: int) -> float:
    """How far (m) the site lies outside the box's geometry (0 inside)."""
    geom = box["geom"]
    local = data.geom_xmat[geom].reshape(3, 3).T @ (data.site_xpos[site] - data.geom_xpos[geom])
    return float(np.linalg.norm(np.maximum(np.abs(local) - model.geom_size[geom], 0.0)))


def _relative_pose(data, body: int, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """Position and quaternion (w, x, y, z) of ``body`` in ``frame``'s (another body's) frame, now."""
    import mujoco

    frame_inv = np.empty(4)
    mujoco.mju_negQuat(frame_inv, data.xquat[frame])
    position, quat = np.empty(3), np.empty(4)
    mujoco.mju_rotVecQuat(position, data.xpos[body] - data.xpos[frame], frame_inv)
    mujoco.mju_mulQuat(quat, frame_inv, data.xquat[body])
    return position, quat


def _weld_here(model, data, eq: int, body1: int, body2: int) -> None:
    """Set a weld's relative pose to the bodies' current one, so switching it on moves nothing.

    MuJoCo's weld ``eq_data`` = anchor (3, in body2's frame), relpose position (3) and quaternion (4)
    of body2 in body1's frame, torquescale (1)."""
    model.eq_data[eq, 0:3] = 0.0
    model.eq_data[eq, 3:6], model.eq_data[eq, 6:10] = _relative_pose(data, body2, body1)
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


def track_run(directory, config: SimConfig = SimConfig(), scene=None, feedforward: Sequence[bool] = (True, False),
              strict: bool = True) -> dict[bool, TrackingReport]:
    """Track a recorded run (a folder `sydebo.records.write_run` or ``Plan.save`` wrote) once per
    ``feedforward`` setting and write the reports into its folder (``tracking.parquet``/``.csv`` and
    ``tracking.json``, via `sydebo.records.write_tracking`). Returns the reports by ``feedforward``.

    A folder that is missing, not a run, of another record version, incomplete (a crashed run) or --
    with ``strict`` -- without its summary table and replay page raises `sydebo.records.RunRecordError`.
    """
    from .records import load_rundata, write_tracking

    settings = list(dict.fromkeys(bool(f) for f in feedforward))
    if not settings:
        raise SimError("track_run needs at least one feedforward setting")
    run = load_rundata(directory, strict=strict, require_complete=True)
    reports = {f: track(run, feedforward=f, scene=scene, config=config) for f in settings}
    write_tracking(directory, reports.values())
    return reports
