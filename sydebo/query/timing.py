"""Timing: the waits for belt boxes, and the retiming after IK that stretches motions to the velocity
limits and re-aims what depends on when a motion ends. The knots (N, dt) of a duration: `draft.knots`.

``query`` below is the `GeometricQuery` whose scene, robot and config apply.
"""

from __future__ import annotations

import math

import numpy as np

from .draft import Draft, Step, ceil_knots, knots, timed_step
from .ik import solve_waypoints
from .state import BoxPlacement

# Rounds of stretching and re-solving belt-box waypoints before a child whose timing still changes is pruned:
# a belt box's grasp and pre-grasp are aimed at two times that both move with the end time, and a motion
# stretched 4x (tests/query/test_timing.py) settled in more than 4 rounds.
_RETIME_ROUNDS = 8


def push_wait(box_position, box_time: float, lane_point, belt_velocity, arrival_time: float) -> float:
    """How long a gripper that is in place at ``arrival_time`` waits for a belt box to reach the push lane:
    the box (at ``box_position`` at ``box_time``) crosses the lane through ``lane_point`` at
    box_time + Δ/|v|, Δ its distance to the lane along the belt; the wait is that minus arrival_time
    (negative: the box has already passed). The notes' example: Δ = 2.05 m, v = 0.033 m/s, arrival
    36.5 s -> 25.62 s."""
    velocity = np.asarray(belt_velocity, dtype=float)
    speed = float(np.linalg.norm(velocity))
    if speed == 0:
        raise ValueError("push_wait needs a moving belt")
    along = float((np.asarray(lane_point, dtype=float) - np.asarray(box_position, dtype=float))[: len(velocity)] @ velocity) / speed
    return box_time + along / speed - arrival_time


def pick_wait(query, placement: BoxPlacement, nominal_end: float) -> float:
    """How long to wait before approaching a belt box so that the approach ends once the box is within
    the pick reach (0 if it already is then, or never will be: then IK reports the failure)."""
    belt = query.config.belt
    if belt is None or not placement.moving:
        return 0.0
    offset = placement.pose[:2, 3] - np.asarray(query.scene.robot.position[:2])
    velocity = placement.velocity[:2]
    # |offset + velocity * s| = pick_reach: the earlier root is when the box enters the reach.
    a, b, c = velocity @ velocity, 2 * offset @ velocity, offset @ offset - belt.pick_reach**2
    discriminant = b * b - 4 * a * c
    if discriminant < 0:
        return 0.0
    entry = placement.time + (-b - math.sqrt(discriminant)) / (2 * a)
    return max(0.0, entry - nominal_end)


def set_wait(query, draft: Draft, seconds: float, before: Step | None, width: float) -> None:
    """Make the draft wait ``seconds`` (not at all unless positive), as a stationary step just before
    ``before`` (None: at the end)."""
    draft.steps = [step for step in draft.steps if step.name != "wait"]
    draft.wait = seconds
    if seconds > 0:
        index = len(draft.steps) if before is None else draft.steps.index(before)
        draft.steps.insert(index, timed_step(query.config.timing, "wait", seconds, "free", width, wait=True))


def retime(query, drafts: list[Draft]) -> None:
    """Stretch the free and hold motions that the IK solutions make too fast, then re-time what depends
    on the end time (``Draft.sync``; also when the end time moved otherwise, e.g. a transit out of reach was
    dropped): waits shrink or grow, and a belt box's grasp moves to where the box
    is at the new end, which is solved again and may need a longer motion in turn; a child whose timing
    has not settled after ``_RETIME_ROUNDS`` rounds is pruned."""
    active = [i for i, draft in enumerate(drafts) if draft.failure is None]
    for round_ in range(_RETIME_ROUNDS + 1):
        moved = {}
        for i in active:
            draft = drafts[i]
            stretched = stretch(query, draft)
            if draft.sync is not None and (stretched or draft.end_time != draft.synced_end):
                steps = draft.sync()
                draft.synced_end = draft.end_time
                if steps and draft.failure is None:
                    moved[i] = steps
        if not moved:
            return
        if round_ == _RETIME_ROUNDS:
            for i in moved:
                drafts[i].fail(f"its timing did not settle in {_RETIME_ROUNDS} rounds of stretching motions to the "
                               f"velocity limits and aiming at the moving box again")
            return
        solve_waypoints(query, drafts, moved)
        active = [i for i in moved if drafts[i].failure is None]


def stretch(query, draft: Draft) -> bool:
    """Time each free or hold motion (a throw's swing and follow-through keep their timing: the release
    is a timed event) to its nominal duration or, if longer, ``velocity_margin`` times
    max_j |Δq_j| / q̇_max,j (from its current IK solutions). Returns whether any duration changed."""
    margin = query.config.timing.velocity_margin
    qd_max = query.robot.planning_limits.qd_max.to(draft.robot.q)
    timed = draft.throw.swing if draft.throw is not None else len(draft.steps)
    q, changed = draft.robot.q, False
    for index, step in enumerate(draft.steps):
        if step.q is None:
            continue
        if index < timed and step.interaction in ("free", "hold"):
            needed = margin * float(((step.q - q).abs() / qd_max).max())
            nominal_N, nominal_dt = step.nominal
            slow = needed > nominal_N * nominal_dt * (1 + 1e-9)
            N, dt = knots(query.config.timing, needed, True, ceil_knots) if slow else step.nominal
            changed |= (N, dt) != (step.N, step.dt)
            step.N, step.dt = N, dt
        q = step.q
    return changed
