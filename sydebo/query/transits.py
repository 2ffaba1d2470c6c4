"""Transits: an extra waypoint before a transfer move (the long move to a pre-grasp, pre-place, pre-release
or pre-push pose), so that the gripper turns high and reaches the pre-pose by a short move at fixed
orientation. Sketching gives one to a move that turns (`wants_transit`), the clearance step to a move
that passes too low; IK moves an unreachable one to its next candidate or drops it. See docs/query.md,
"Transits and clearance".

``query`` below is the `GeometricQuery` whose config applies.
"""

from __future__ import annotations

import logging

import numpy as np

from .draft import Draft, Step, knots
from .geometry import Z, elevation, transform, translated

logger = logging.getLogger(__name__)


def wants_transit(query, draft: Draft, step: Step) -> bool:
    """Whether a transfer move needs a transit by the rules of ``TransitConfig`` (the approach axis's
    elevation changes by more than ``min_turn``, e.g. a top grasp to a level gripper, or the TCP travels
    farther than ``min_distance``)."""
    config = query.config.transit
    if config is None or step.target is None:
        return False
    start = draft.pose_before(step)
    if abs(elevation(start) - elevation(step.target)) > config.min_turn:
        return True
    distance = float(np.linalg.norm(step.target[:2, 3] - start[:2, 3]))
    return config.min_distance is not None and distance > config.min_distance


def transit_candidates(query, draft: Draft, transit: Step) -> list[np.ndarray]:
    """Where a transit may go, in order of preference: the pre-pose raised by ``transit.rise`` (travel,
    then turn and lower onto it), else the start position with the pre-pose's orientation (turn where
    the move starts, lifted off its contact, then travel): a level gripper raised over a box near the
    base folds the arm beyond its elbow limit; else the same raised by ``transit.rise`` (turning right
    above the start can still sweep the fingers over its table)."""
    pre = next(s for s in draft.steps if s.transit is transit).target
    rise = query.config.transit.rise * Z
    turn_at_start = transform(pre[:3, :3], transit.start_pose[:3, 3])
    return [translated(pre, rise), turn_at_start, translated(turn_at_start, rise)]


def transit_target(query, draft: Draft, transit: Step) -> np.ndarray:
    """The waypoint of the candidate the transit aims at now."""
    return transit_candidates(query, draft, transit)[transit.candidate]


def next_candidate(query, draft: Draft, transit: Step) -> bool:
    """Aim the transit at its next candidate; False when it has tried them all."""
    if transit.candidate + 1 >= len(transit_candidates(query, draft, transit)):
        return False
    transit.candidate += 1
    transit.target = transit_target(query, draft, transit)
    return True


def insert_transit(query, draft: Draft, step: Step) -> Step:
    """Put a transit before the transfer ``step``: it takes the step's timing, interaction and finger
    command and the step becomes the descent onto its pre-pose."""
    config = query.config.transit
    index = draft.steps.index(step)
    start = draft.pose_before(step)
    transit = Step("transit", step.interaction, step.N, step.dt, step.gripper_width, None,
                   nominal=step.nominal, checked=True, optional=True, start_pose=start,
                   clears_own_box=step.clears_own_box)
    step.N, step.dt = knots(query.config.timing, config.descent_duration, True, round)
    step.nominal = (step.N, step.dt)
    step.transit = transit
    draft.steps.insert(index, transit)
    transit.target = transit_target(query, draft, transit)
    return transit


def drop_transit(draft: Draft, transit: Step) -> None:
    """Remove an unreachable transit; the move it preceded gets its timing back."""
    step = next(s for s in draft.steps if s.transit is transit)
    step.N, step.dt = transit.N, transit.dt
    step.nominal = transit.nominal
    step.transit, step.transit_dropped = None, True
    draft.steps.remove(transit)
    logger.debug("%s: transit out of reach, dropped", draft.action.name)
