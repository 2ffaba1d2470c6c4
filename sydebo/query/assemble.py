"""The last step: each draft becomes a `MotionRequest`, its steps `MotionSegment`s chained in time and
joint state (each starts where the previous one ends), with the world and robot state after the action.

``query`` below is the `GeometricQuery` whose config applies.
"""

from __future__ import annotations

import torch

from .draft import Draft
from .segments import MotionRequest, MotionSegment, ThrowRelease
from .state import RobotState


def assemble(query, drafts: list[Draft]) -> list[MotionRequest]:
    """One request per draft, in order: the failure of a pruned one, else its segments and end state (the
    TCP poses of all final joint vectors in one FK call)."""
    alive = [i for i, d in enumerate(drafts) if d.failure is None]
    final_tcp = dict(zip(alive, query.tcp_pose(torch.stack([drafts[i].final_q for i in alive])))) if alive else {}
    requests = []
    for i, draft in enumerate(drafts):
        if draft.failure is not None:
            requests.append(MotionRequest(draft.action, (), None, None, draft.robot.time, draft.failure, draft.wait))
            continue
        segments, throw = _segments(query, draft)
        t_end = draft.end_time
        world, at_contact = draft.finish(final_tcp[i], t_end)
        last = segments[-1]
        robot = RobotState(last.goal_q, last.goal_qd, t_end, last.gripper_width, at_contact)
        requests.append(MotionRequest(draft.action, segments, world, robot, draft.robot.time, None, draft.wait, throw))
    return requests


def _segments(query, draft: Draft) -> tuple[tuple[MotionSegment, ...], ThrowRelease | None]:
    """The draft's segments and a throw's release (at the swing's end, as the durations are now)."""
    zero = torch.zeros_like(draft.robot.q)
    throw = None
    if draft.throw is not None:
        info = draft.throw
        release_time = draft.robot.time + sum(step.duration for step in draft.steps[: info.swing + 1])
        throw = ThrowRelease(release_time, info.tcp_pose, info.position, info.velocity, info.flight_time,
                             info.target, draft.steps[info.swing].q, info.qd, info.speed_ratio)
    q, qd, t = draft.robot.q, draft.robot.qd, draft.robot.time
    box = draft.action.box
    segments = []
    for index, step in enumerate(draft.steps):
        goal_q = q if step.q is None else step.q
        goal_qd = throw.qd if throw is not None and index == draft.throw.swing else zero
        segments.append(MotionSegment(draft.action.name, step.name, step.interaction, q, goal_q, qd, goal_qd, step.N,
                                      step.dt, t, box, step.gripper_width, query.config.gripper.force,
                                      step.q is None, step.target, step.checked, step.clears_own_box))
        q, qd, t = goal_q, goal_qd, t + step.duration
    return tuple(segments), throw
