"""Tracking: a plan executed on the MuJoCo plant (`sydebo.sim.plant`) at 1 kHz, and its errors.

A held box is welded to the last link for the segments whose ``held_object`` names it (and through a
wait between two segments that both hold it): the weld is switched on at the pose the box has when the
hold starts -- only if the gripper's centre (the robot's TCP frame) is then inside the box, within
``grasp_tolerance``; otherwise the segment is reported as not grasped and nothing is welded -- and off
when it ends, so a thrown box flies off with the hand's velocity. Each 1 ms step is one
`mujoco.mj_step` with the controller's torque held over it (so ``"rk4"`` is really RK4).

**Controller** (the paper's, notes §7.4): joint-level PD in inverse-dynamics form at every 1 ms step,
``tau = M(q) (qdd_ref + kp (q_ref - q) + kd (qd_ref - qd)) + b(q, qd)`` with kp = 100, kd = 20, where
M and b come from the controller's own MuJoCo model (`ControllerModel`: the same URDF without the
scene) **plus the held box**: while a box is welded, the controller's model carries a payload body
with the box's mass, inertia and pose in the hand (``SimConfig.payload_model``; False leaves it out,
so the box's weight is a disturbance the PD rejects only in part). The feed-forward enters as an
acceleration: ``feedforward=True`` takes qdd_ref from the plan's torques, the acceleration the
planning model (`sydebo.dynamics.forward_dynamics`) gives them at the reference state -- with the held
box merged into the arm for the pieces the planner optimised that way (``info["pieces"][i]
["payload"]``), so the plan's torques carry the box -- (``SimConfig.reference_acceleration =
"spline"`` takes the interpolant's second derivative instead); ``feedforward=False`` is PD only
(qdd_ref = 0, gravity, Coriolis and the payload still compensated). The reference q_ref, qd_ref is
the cubic Hermite interpolant of the plan's knots. Torques are clipped at the URDF effort limits; a
segment that needs more is reported (per segment: ``saturated_fraction``, ``max_torque_ratio``,
``followed``, ``reason``).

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

from ..robot import RobotModel
from ..trajectory import RunData, as_rundata
from .plant import (BOX_BIT, FINGERTIPS, ROBOT_BIT, STATIC_BIT, ControllerModel, SimConfig, SimError, SimModel,
                    outside_box, relative_pose, weld_here, build_model)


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
    from ..robot import with_payload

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
    from ..dynamics import forward_dynamics, gravity_torques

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
    from ..scenes import Scene, load_scene, scene_from_dict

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

    from ..kinematics import frame_pose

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
                outside = outside_box(model, data, box, sim.tcp_site)
                if outside > config.grasp_tolerance:
                    missed.setdefault(int(ref.segment[i]), f"{held} not grasped: the gripper's centre is {outside:.3g} m "
                                                          f"outside it when the hold starts")
                else:
                    weld_here(model, data, box["eq"], box["body"], sim.hand_body)
                    data.eq_active[box["eq"]] = 1
                    model.geom_conaffinity[box["geom"]] = STATIC_BIT | BOX_BIT
                    if config.payload_model:
                        b = box["body"]
                        controller.hold(model.body_mass[b], model.body_inertia[b], model.body_ipos[b],
                                        model.body_iquat[b], *relative_pose(data, b, sim.hand_body))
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


def track_run(directory, config: SimConfig = SimConfig(), scene=None, feedforward: Sequence[bool] = (True, False),
              strict: bool = True) -> dict[bool, TrackingReport]:
    """Track a recorded run (a folder `sydebo.records.write_run` or `sydebo.records.save_plan` wrote) once per
    ``feedforward`` setting and write the reports into its folder (``tracking.parquet``/``.csv`` and
    ``tracking.json``, via `sydebo.records.write_tracking`). Returns the reports by ``feedforward``.

    A folder that is missing, not a run, of another record version, incomplete (a crashed run) or --
    with ``strict`` -- without its summary table and replay page raises `sydebo.records.RunRecordError`.
    """
    from ..records import load_rundata, write_tracking

    settings = list(dict.fromkeys(bool(f) for f in feedforward))
    if not settings:
        raise SimError("track_run needs at least one feedforward setting")
    run = load_rundata(directory, strict=strict, require_complete=True)
    reports = {f: track(run, feedforward=f, scene=scene, config=config) for f in settings}
    write_tracking(directory, reports.values())
    return reports
