"""The plant driven step by step: command a reference, step 1 ms, observe.

`Simulation` builds the plant (`sydebo.sim.plant`) for a scene and a disturbance once; then, at every
step, an executor (or `sydebo.sim.track`, which is built on it) calls

* `Simulation.command`: the reference the controller follows from now on -- ``q_ref, qd_ref``, the
  feed-forward acceleration ``qdd_ff`` and the box the plan holds (or None); it may change at any step
  (a new plan's remainder);
* `Simulation.step`: the controller's torque, clipped at the limits, held over one `mujoco.mj_step`;
* `Simulation.state`: the true state, arm joints, box poses and velocities, the robot's and the
  obstacles' contacts in the last step.

**Controller** (the paper's, notes §7.4): ``tau = M(q) (qdd_ff + kp (q_ref - q) + kd (qd_ref - qd)) +
b(q, qd)``, M and b from the controller's own model (`ControllerModel`: the URDF without the scene,
with the held box as its payload when ``SimConfig.payload_model``; the catalogue mass, whatever the
disturbance's mass scale), clipped at the torque limits.

**Grasps.** When the commanded box changes, the box held so far is let go (its weld off, its contacts
with the robot back on) and the new one is welded to the last link at its current relative pose --
only if the gripper's centre (the robot's TCP frame) is then inside it within
``SimConfig.grasp_tolerance``; otherwise nothing is welded and the attempt is reported as missed
(`GraspAttempt`). A welded box does not collide with the robot.

**Belt.** Before every step the belt's slide joint is set to its prescribed travel and speed
(`SimModel.belt_travel`), so the belt runs at the disturbed speed from the disturbed start time
whatever it carries, and friction carries the boxes on it. Boxes that start on a running belt start
with its velocity.

**Contacts.** After every step the contacts of robot geoms, and of boxes with the scene's obstacles
(which nothing should touch), are logged (the robot's or the box's geom first, the time of the step's
start, penetration depth in m, normal force in N from `mujoco.mj_contactForce`):
`Simulation.contact_log` is the whole execution's, `state().contacts` the last step's.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np
import pandas as pd

from ..robot import RobotModel
from .disturbance import Disturbance
from .errors import SimError
from .plant import BOX_BIT, ROBOT_BIT, STATIC_BIT, ControllerModel, SimConfig, SimModel, build_model, outside_box, \
    relative_pose, weld_here

CONTACT_COLUMNS = ("t", "geom_a", "geom_b", "depth", "force")
SETTLE_WINDOW = 0.1  # s: the settled boxes' velocities are their mean over this last part of the settling


@dataclasses.dataclass(frozen=True)
class Contact:
    """One contact point of a robot geom (``geom_a``) with another geom, or of a box (``geom_a``) with an
    obstacle, at time ``t`` (s): its penetration ``depth`` (m, >= 0) and normal ``force`` (N)."""

    t: float
    geom_a: str
    geom_b: str
    depth: float
    force: float


@dataclasses.dataclass(frozen=True)
class GraspAttempt:
    """A hold that started at ``t``: whether ``box`` was welded, and how far (m) the gripper's centre
    was outside it (``outside``: 0 inside)."""

    t: float
    box: str
    outside: float
    grasped: bool

    def reason(self) -> str:
        return f"{self.box} not grasped: the gripper's centre is {self.outside:.3g} m outside it when the hold starts"


@dataclasses.dataclass
class SimState:
    """The true simulated state at time ``t`` (s). Poses are world xyz (m) then the unit quaternion
    (w, x, y, z); velocities linear (m/s) then angular (rad/s), both in world axes. ``held``: the box
    welded to the gripper (None: none). ``contacts``: the robot's and the obstacles' contacts in the last step."""

    t: float
    q: np.ndarray
    qd: np.ndarray
    box_poses: dict[str, np.ndarray]
    box_velocities: dict[str, np.ndarray]
    held: str | None
    contacts: list[Contact]


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What one step applied: the clipped torques (N m) and the peak |tau| over its limit before clipping."""

    tau: np.ndarray
    torque_ratio: float

    @property
    def saturated(self) -> bool:
        return self.torque_ratio > 1.0


class Simulation:
    """The plant for ``scene`` (None: the robot alone) in the world ``disturbance`` describes, with the
    arm at ``q0, qd0`` at time ``t0`` (s) and the controller holding that state until commanded."""

    def __init__(self, scene=None, config: SimConfig = SimConfig(), disturbance: Disturbance | None = None,
                 robot: RobotModel | None = None, q0: Sequence[float] | None = None,
                 qd0: Sequence[float] | None = None, t0: float = 0.0):
        import mujoco

        self.config = config
        self.plant: SimModel = build_model(scene, config, robot, disturbance)
        self.model = self.plant.model
        self.controller = ControllerModel(config, self.plant.robot)
        nq = self.plant.robot.nq
        q0 = np.zeros(nq) if q0 is None else np.asarray(q0, dtype=float)
        qd0 = np.zeros(nq) if qd0 is None else np.asarray(qd0, dtype=float)
        self.data = mujoco.MjData(self.model)
        self.data.time = t0
        self.data.qpos[self.plant.qpos] = q0
        self.data.qvel[self.plant.dofs] = qd0
        belt_speed = self.plant.belt_travel(t0)[1]
        if belt_speed > 0:
            direction = self.plant.belt_velocity / np.linalg.norm(self.plant.belt_velocity)
            for name in self.plant.belt_boxes:
                dof = self.plant.boxes[name]["dof"]
                self.data.qvel[dof: dof + 3] = belt_speed * direction
        self._drive_belt()
        mujoco.mj_forward(self.model, self.data)
        self.q_ref, self.qd_ref, self.qdd_ff = q0.copy(), qd0.copy(), np.zeros(nq)
        self.held: str | None = None  # the box the commands hold ...
        self.welded: str | None = None  # ... and the box the gripper really holds (None when the grasp missed)
        self.grasps: list[GraspAttempt] = []
        self._contacts: list[tuple[float, int, int, float, float]] = []  # t, geom a, geom b, depth, force
        self._last_contacts: list[Contact] = []

    # -- commanding ----------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return float(self.data.time)

    def command(self, q_ref, qd_ref, qdd_ff=None, held: str | None = None) -> GraspAttempt | None:
        """Follow ``q_ref, qd_ref`` (rad, rad/s) with the feed-forward acceleration ``qdd_ff`` (rad/s²,
        None: 0) from this step on, holding box ``held`` (None: none). A change of ``held`` lets the
        box held so far go and tries to grasp the new one: returns that attempt (else None). Leaves the
        kinematics (`fingertip_positions`) current."""
        import mujoco

        mujoco.mj_kinematics(self.model, self.data)  # poses at the current state (mj_step leaves the previous ones)
        attempt = None
        if held != self.held:
            if held is not None and held not in self.plant.boxes:
                raise SimError(f"cannot hold {held!r}: the scene has no such box")
            self._release()
            if held is not None:
                attempt = self._grasp(held)
            self.held = held
        self.q_ref = np.asarray(q_ref, dtype=float)
        self.qd_ref = np.asarray(qd_ref, dtype=float)
        self.qdd_ff = np.zeros_like(self.q_ref) if qdd_ff is None else np.asarray(qdd_ff, dtype=float)
        return attempt

    def _release(self) -> None:
        if self.welded is None:
            return
        box = self.plant.boxes[self.welded]
        self.data.eq_active[box["eq"]] = 0
        self.model.geom_conaffinity[box["geom"]] = ROBOT_BIT | STATIC_BIT | BOX_BIT
        self.controller.release()
        self.welded = None

    def _grasp(self, name: str) -> GraspAttempt:
        model, data, plant = self.model, self.data, self.plant
        box = plant.boxes[name]
        outside = outside_box(model, data, box, plant.tcp_site)
        attempt = GraspAttempt(self.t, name, outside, outside <= self.config.grasp_tolerance)
        self.grasps.append(attempt)
        if attempt.grasped:
            weld_here(model, data, box["eq"], box["body"], plant.hand_body)
            data.eq_active[box["eq"]] = 1
            model.geom_conaffinity[box["geom"]] = STATIC_BIT | BOX_BIT
            if self.config.payload_model:  # the controller knows the catalogue box, not the disturbed mass
                body, scale = box["body"], plant.disturbance.box_mass_scale
                self.controller.hold(model.body_mass[body] / scale, model.body_inertia[body] / scale,
                                     model.body_ipos[body], model.body_iquat[body],
                                     *relative_pose(data, body, plant.hand_body))
            self.welded = name
        return attempt

    # -- stepping ------------------------------------------------------------------------------
    def step(self) -> StepResult:
        """One step of ``SimConfig.timestep``: the controller's torque for the commanded reference,
        clipped at the limits and held over one `mujoco.mj_step` (so ``"rk4"`` is really RK4)."""
        import mujoco

        plant, data, config = self.plant, self.data, self.config
        q, qd = data.qpos[plant.qpos], data.qvel[plant.dofs]
        tau = self.controller.inverse_dynamics(
            q, qd, self.qdd_ff + config.kp * (self.q_ref - q) + config.kd * (self.qd_ref - qd))
        limits = plant.torque_limits
        ratio = float(np.max(np.abs(tau) / limits))
        clipped = np.clip(tau, -limits, limits)
        data.qfrc_applied[:] = 0.0
        data.qfrc_applied[plant.dofs] = clipped
        t = self.t
        self._drive_belt()
        mujoco.mj_step(self.model, data)
        self._log_contacts(t)
        return StepResult(clipped, ratio)

    def _drive_belt(self) -> None:
        if self.plant.belt_qpos is not None:
            travel, speed = self.plant.belt_travel(self.t)
            self.data.qpos[self.plant.belt_qpos] = travel
            self.data.qvel[self.plant.belt_qvel] = speed

    def _log_contacts(self, t: float) -> None:
        import mujoco

        data, robot, obstacle = self.data, self.plant.robot_geoms, self.plant.obstacle_geoms
        self._last_contacts = []
        if data.ncon == 0:
            return
        pairs = data.contact.geom[: data.ncon]
        logged = robot | obstacle
        hits = np.flatnonzero(logged[pairs[:, 0]] | logged[pairs[:, 1]])
        force = np.empty(6)
        for i in hits:
            a, b = (int(g) for g in pairs[i])
            if obstacle[a] or (robot[b] and not robot[a]):
                a, b = b, a
            mujoco.mj_contactForce(self.model, data, int(i), force)
            record = (t, a, b, max(0.0, -float(data.contact.dist[i])), float(force[0]))
            self._contacts.append(record)
            self._last_contacts.append(Contact(t, self.plant.geom_name(a), self.plant.geom_name(b), *record[3:]))

    # -- observing -----------------------------------------------------------------------------
    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self.plant.qpos].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel[self.plant.dofs].copy()

    def fingertip_positions(self) -> np.ndarray:
        """[2, 3] world positions of the WSG fingertip frames (current after `command` or `state`)."""
        return self.data.site_xpos[list(self.plant.fingertip_sites)].copy()

    def box_positions(self) -> dict[str, np.ndarray]:
        return {name: self.data.qpos[box["qpos"]: box["qpos"] + 3].copy() for name, box in self.plant.boxes.items()}

    def state(self) -> SimState:
        """The true state now (see `SimState`)."""
        import mujoco

        data = self.data
        mujoco.mj_kinematics(self.model, data)
        poses, velocities = {}, {}
        for name, box in self.plant.boxes.items():
            poses[name] = data.qpos[box["qpos"]: box["qpos"] + 7].copy()
            dof = box["dof"]
            rotation = data.xmat[box["body"]].reshape(3, 3)  # a free joint's angular velocity is in the body frame
            velocities[name] = np.concatenate([data.qvel[dof: dof + 3], rotation @ data.qvel[dof + 3: dof + 6]])
        return SimState(self.t, self.q, self.qd, poses, velocities, self.welded, list(self._last_contacts))

    def contact_log(self) -> pd.DataFrame:
        """Every contact point of a robot geom or an obstacle in every step so far: ``t`` (the step's
        start, s), ``geom_a`` (the robot's, else the box's), ``geom_b`` (the obstacle, for a box),
        ``depth`` (m), ``force`` (N, normal)."""
        rows = [(t, self.plant.geom_name(a), self.plant.geom_name(b), depth, force)
                for t, a, b, depth, force in self._contacts]
        return pd.DataFrame(rows, columns=list(CONTACT_COLUMNS))

    def hold_still(self, duration: float) -> None:
        """Let every box go and hold the arm at the last commanded position (at rest) for ``duration`` s."""
        self.command(self.q_ref, np.zeros_like(self.q_ref), None, held=None)
        for _ in range(int(round(duration / self.config.timestep))):
            self.step()

    def settled_state(self, duration: float) -> SimState:
        """`hold_still` for ``duration`` s, then the state, with each box's linear velocity the mean over
        the last `SETTLE_WINDOW` (its displacement over that time): a box resting on another chatters at
        1 kHz with instantaneous speeds of about 1 cm/s while it creeps by a fraction of a millimetre a
        second."""
        window = min(SETTLE_WINDOW, duration)
        self.hold_still(duration - window)
        before = self.box_positions()
        self.hold_still(window)
        state = self.state()
        if window <= 0:
            return state
        velocities = {name: np.concatenate([(state.box_poses[name][:3] - before[name]) / window, v[3:]])
                      for name, v in state.box_velocities.items()}
        return dataclasses.replace(state, box_velocities=velocities)
