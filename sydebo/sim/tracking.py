"""Tracking: a plan executed on the MuJoCo plant at 1 kHz (`sydebo.sim.simulation`), its errors and outcome.

`track` samples the plan at the simulator's steps (`reference`) and commands it step by step into a
`Simulation` (the controller, the grasp rule, the belt and the contacts are described there). The box
held at a step is its segment's ``held_object`` (and, through a wait between two segments that both
hold it, that box), so a hold welds its box when it starts and lets it go when it ends: a thrown box
flies off with the hand's velocity.

**Reference.** q_ref, qd_ref are the cubic Hermite interpolant of the plan's knots; between segments
(a wait) the last state is held. The feed-forward enters as an acceleration: ``feedforward=True``
takes it from the plan's torques, the acceleration the planning model
(`sydebo.dynamics.forward_dynamics`) gives them at the reference state -- with the held box merged
into the arm for the pieces the planner optimised that way (``info["pieces"][i]["payload"]``), so the
plan's torques carry the box -- (``SimConfig.reference_acceleration = "spline"`` takes the
interpolant's second derivative instead); ``feedforward=False`` is PD only (zero feed-forward;
gravity, Coriolis and the payload still compensated by the controller's model).

**Report.** Errors are commanded minus simulated: joint errors, and fingertip (Cartesian) errors, the
distance between commanded and simulated position of each WSG fingertip frame
(``wsg_fingertip_left/right``), the larger of the two at each step; per segment also the torque
saturation and whether it was followed, with the reason when not. With a scene, the world then runs on
for ``SimConfig.settle_time`` (the arm holding its last pose, every box let go) and the report's
``outcome`` (`sydebo.sim.outcome`) judges the execution on the simulated state.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np
import pandas as pd
import torch

from ..robot import RobotModel, load_robot
from ..threads import on_library_threads
from ..trajectory import CARRYING, RunData, as_rundata
from .disturbance import Disturbance
from .errors import SimError
from .outcome import Outcome, evaluate_outcome
from .plant import FINGERTIPS, SimConfig, SimModel
from .simulation import Simulation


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
    outcome: Outcome | None = None  # the execution judged on the simulated world (None: no scene)

    @property
    def followed(self) -> bool:
        return bool(self.segments["followed"].all())

    def summary(self) -> dict[str, float]:
        return {"feedforward": self.feedforward, "fingertip_error_mean": self.fingertip_error_mean,
                "fingertip_error_max": self.fingertip_error_max, "joint_error_max": self.joint_error_max,
                "segments_not_followed": int((~self.segments["followed"]).sum())}


def resolve_scene(run: RunData, scene):
    """The scene a run is executed in: ``scene`` (a `Scene`, a name or path), else the run's own (its
    recorded scene data, else its scene name); False or nothing known: None (the robot alone)."""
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


@on_library_threads
def track(plan_or_rundata: Any, feedforward: bool = True, scene=None, config: SimConfig = SimConfig(),
          disturbance: Disturbance | None = None) -> TrackingReport:
    """Execute a plan (`RunData` or the planner's ``Plan``) on the MuJoCo plant; see the module docstring.

    ``scene``: a `Scene`, a scene name or path, None (the run's own scene if it names one, else the
    robot alone) or False (the robot alone, whatever the run says). ``disturbance``: the true world
    against that scene (None: the scene as it is). With a scene, the world then runs on for
    ``config.settle_time`` with every box let go and the report's ``outcome`` judges the result.
    """
    from ..kinematics import frame_pose

    run = as_rundata(plan_or_rundata)
    if not run.segments:
        raise SimError("the plan has no segments to track")
    scene_obj = resolve_scene(run, scene)
    if scene_obj is not None:
        names = {box.name for box in scene_obj.boxes}
        for segment in run.segments:
            if segment.held_object is not None and segment.held_object not in names:
                raise SimError(f"segment {segment.action!r} holds {segment.held_object!r}, which the scene lacks")
    robot = load_robot("iiwa7")
    ref = reference(run, config.timestep, robot)
    qdd_ff = (ref.qdd_dynamics if config.reference_acceleration == "dynamics" else ref.qdd_spline) if feedforward \
        else np.zeros_like(ref.q)
    simulation = Simulation(scene_obj, config, disturbance, robot, q0=ref.q[0], qd0=ref.qd[0], t0=ref.t[0])
    sim = simulation.plant

    count = ref.t.size
    q_log, tau_log = np.empty((count, 7)), np.empty((count, 7))
    tips = np.empty((count, 2, 3))
    box_log = {name: np.empty((count, 3)) for name in sim.boxes}
    raw_ratio = np.empty(count)
    held_at = _held_objects(run, ref) if sim.boxes else [None] * count
    missed: dict[int, str] = {}  # segment -> why its box was not grasped
    for i in range(count):
        attempt = simulation.command(ref.q[i], ref.qd[i], qdd_ff[i], held_at[i])
        if attempt is not None and not attempt.grasped:
            missed.setdefault(int(ref.segment[i]), attempt.reason())
        q_log[i] = simulation.data.qpos[sim.qpos]
        tips[i] = simulation.fingertip_positions()
        for name, position in simulation.box_positions().items():
            box_log[name][i] = position
        applied = simulation.step()
        raw_ratio[i], tau_log[i] = applied.torque_ratio, applied.tau
    saturated = raw_ratio > 1.0
    outcome = None
    if scene_obj is not None:
        settled = simulation.settled_state(config.settle_time)
        outcome = evaluate_outcome(run, scene_obj, settled, simulation.contact_log(), sim.free_box_position)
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
        fingertip=tips, box_positions=box_log, config=config, outcome=outcome)


def hold_end(segment) -> float:
    """When a segment holding a box lets it go: at the end of its last carrying piece (``info["pieces"]``
    of mode hold or throw) when free pieces follow it -- a throw's follow-through after the swing --,
    else at the segment's end."""
    pieces = segment.info.get("pieces", [])
    knot, end = 0, None
    for piece in pieces:
        knot += piece["N"]
        if piece.get("mode") in CARRYING:
            end = knot
    return segment.t_end if end is None else float(segment.t[end])


def _held_objects(run: RunData, ref: Reference) -> list[str | None]:
    """The box the plan holds at each step: its segment's ``held_object`` until the segment lets it go
    (`hold_end`); in a wait between two segments, the box both of them hold (None otherwise)."""
    held = [s.held_object for s in run.segments]
    ends = [hold_end(s) for s in run.segments]
    ends = [end if end < s.t_end else math.inf for s, end in zip(run.segments, ends)]  # let go mid-segment
    out = []
    for t, segment, waiting in zip(ref.t.tolist(), ref.segment.tolist(), ref.waiting.tolist()):
        box = held[segment]
        if waiting and (segment + 1 >= len(held) or held[segment + 1] != box):
            box = None
        if not waiting and t >= ends[segment]:
            box = None
        out.append(box)
    return out


def track_run(directory, config: SimConfig = SimConfig(), scene=None, feedforward: Sequence[bool] = (True, False),
              strict: bool = True, disturbance: Disturbance | None = None) -> dict[bool, TrackingReport]:
    """Track a recorded run (a folder `sydebo.records.write_run` or `sydebo.records.save_plan` wrote) once per
    ``feedforward`` setting and write the reports into its folder (``tracking.parquet``/``.csv`` and
    ``tracking.json``, via `sydebo.records.write_tracking`). Returns the reports by ``feedforward``;
    ``disturbance`` as in `track`.

    A folder that is missing, not a run, of another record version, incomplete (a crashed run) or --
    with ``strict`` -- without its summary table and replay page raises `sydebo.records.RunRecordError`.
    """
    from ..records import load_rundata, write_tracking

    settings = list(dict.fromkeys(bool(f) for f in feedforward))
    if not settings:
        raise SimError("track_run needs at least one feedforward setting")
    run = load_rundata(directory, strict=strict, require_complete=True)
    reports = {f: track(run, feedforward=f, scene=scene, config=config, disturbance=disturbance) for f in settings}
    write_tracking(directory, reports.values())
    return reports
