"""The symbolic situation an executor observes, and the symbolic search from it.

The plan's actions say, at every moment, which facts of the scene's PDDL task
(`sydebo.symbolic.problem_from_scene`) hold: the task's initial state with the effects of every action
executed so far (`SymbolicSituation.state`). Of these the executor checks the places of the boxes that
wait on a surface -- ``(on box table)``, ``(on box belt)`` -- against what it sees (`observed_place`, to
`PLACE_HEIGHT_TOLERANCE` for the sensor's noise): a box seen anywhere else for `CONFIRM_TIME` on end
(knocked off the belt or a table, tipped over, pushed onto another table or into a bin) has changed the
symbolic situation.

The observed symbolic state is the expected one with that box's place replaced by the one seen --
``(on box table)``, ``(in box bin)``, or none for a box on no surface and in no bin (on the floor,
tipped over, in the air), which then also obstructs no other box -- and the goals are searched again
from it (`SymbolicSituation.resequence`):

* a goal that holds in the observed state needs no action (a box knocked into its bin);
* a goal that no sequence of actions reaches from it (relaxed reachability: no action picks a box up
  from the floor) is *unreachable*, reported with where its box was seen, and every action of a box
  left with no goal to reach is dropped;
* the plan's remaining actions, less the dropped ones, are kept when they still apply from the
  observed state and reach every reachable goal (their geometry stays valid); otherwise the task is
  decomposed at the observed state (`sydebo.symbolic.decompose`) and every subtask whose planned
  actions do not reach its goals is searched again (pyperplan's breadth-first search), its new
  actions taking the place of its planned ones.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping, Sequence

import numpy as np
from pyperplan.search import breadth_first_search
from pyperplan.task import Task

from ..scenes import Scene
from ..symbolic import decompose, fact_arguments, fact_predicate, problem_from_scene
from ..symbolic.task import relaxed_reachable
from .errors import SimError
from .outcome import observed_place

PLACE_HEIGHT_TOLERANCE = 0.02  # m: a box this close to a surface's top stands on it (sensor noise of a few mm)
CONFIRM_TIME = 0.5  # s: a box must be seen away from its place this long on end (not a jolt of the belt)
UNSUPPORTED = "no surface or bin"  # the place of a box on the floor, tipped over, on another box or in the air


@dataclasses.dataclass(frozen=True)
class PlaceChange:
    """Box ``box`` expected on ``expected`` (a surface) and seen at ``observed`` (a surface, a bin or
    `UNSUPPORTED`), its centre at ``position`` (m, world)."""

    box: str
    expected: str
    observed: str
    position: tuple[float, float, float]

    def describe(self) -> str:
        x, y, z = self.position
        return f"{self.box} expected on {self.expected}, seen on {self.observed} at ({x:.2f}, {y:.2f}, {z:.2f}) m"


@dataclasses.dataclass(frozen=True)
class Resequenced:
    """The remainder of a plan searched again from an observed state: ``actions``, in order;
    ``unreachable`` (goal -> why), ``satisfied`` (goals that hold already), ``searched`` (the goals of
    the subtasks whose actions the search replaced) and ``dropped`` (the plan's actions left out)."""

    actions: tuple[str, ...]
    unreachable: Mapping[str, str]
    satisfied: tuple[str, ...]
    searched: tuple[str, ...]
    dropped: tuple[str, ...]

    def describe(self) -> str:
        parts = [f"goal {goal} unreachable: {why}" for goal, why in self.unreachable.items()]
        parts += [f"goal {goal} holds already" for goal in self.satisfied]
        parts += [f"goal {goal} searched again" for goal in self.searched]
        if self.dropped:
            boxes = sorted({_box(a) for a in self.dropped if _box(a) is not None})
            parts.append(f"{len(self.dropped)} planned actions of {', '.join(boxes)} dropped")
        return "; ".join(parts) or "the plan's actions still reach every goal"


class SymbolicSituation:
    """The symbolic state of ``scene``'s task along a plan's actions, and what is seen of it (module
    docstring)."""

    def __init__(self, scene: Scene):
        self.scene = scene
        self.task = problem_from_scene(scene).load()
        self.operators = {op.name: op for op in self.task.operators}
        self.boxes = {box.name for box in scene.boxes}
        self._overrides: list[tuple[int, PlaceChange]] = []  # (before action, change) once acted on
        self._away: dict[str, tuple[float, str]] = {}  # box -> (since when, where) it is seen off its place
        self._states: dict[tuple, frozenset[str]] = {}  # (actions done, changes acted on) -> the state

    # -- expected ---------------------------------------------------------------------------------
    def state(self, actions: Sequence[str], done: int) -> frozenset[str]:
        """The facts that hold after the first ``done`` of ``actions`` (the place changes acted on
        applied where they were). Kept per prefix: the executor asks at every observation."""
        key = (tuple(actions[:done]), len(self._overrides))
        if key not in self._states:
            state = frozenset(self.task.initial_state)
            for index, action in enumerate(actions[:done]):
                state = self._apply(self._overridden(state, index), action)
                if state is None:
                    raise SimError(f"action {index} {action} does not apply to the symbolic state it is executed in")
            self._states[key] = self._overridden(state, done)
        return self._states[key]

    def _apply(self, state: frozenset[str], action: str) -> frozenset[str] | None:
        """``state`` after ``action``, or None when the action does not apply to it."""
        operator = self.operators.get(action)
        return operator.apply(state) if operator is not None and operator.applicable(state) else None

    def _overridden(self, state: frozenset[str], index: int) -> frozenset[str]:
        for at, change in self._overrides:
            if at == index:
                state = self.observed_state(state, [change])
        return state

    def places(self, state: frozenset[str]) -> dict[str, str]:
        """Box -> the surface it waits on in ``state`` (its ``(on box surface)`` fact)."""
        return {fact_arguments(f)[0]: fact_arguments(f)[1] for f in state
                if fact_predicate(f) == "on" and fact_arguments(f)[0] in self.boxes}

    # -- observed ---------------------------------------------------------------------------------
    def change(self, box: str, expected: str, pose: np.ndarray) -> PlaceChange | None:
        """The change of ``box``'s place if, at its observed ``pose``, it is not on ``expected``."""
        seen = observed_place(self.scene, box, pose, PLACE_HEIGHT_TOLERANCE) or UNSUPPORTED
        return None if seen == expected else PlaceChange(box, expected, seen, tuple(float(v) for v in pose[:3]))

    def watch(self, t: float, state: frozenset[str], poses: Mapping[str, np.ndarray]) -> list[PlaceChange]:
        """The boxes of ``state`` waiting on a surface that have been seen elsewhere (``poses``: box ->
        its last observed pose, xyz and quaternion w, x, y, z) for `CONFIRM_TIME` up to ``t``."""
        changes = []
        for box, expected in sorted(self.places(state).items()):
            change = self.change(box, expected, poses[box]) if box in poses else None
            if change is None:
                self._away.pop(box, None)
                continue
            since, where = self._away.get(box, (t, change.observed))
            if where != change.observed:
                since = t
            self._away[box] = (since, change.observed)
            if t - since >= CONFIRM_TIME - 1e-9:
                changes.append(change)
        return changes

    def away(self, box: str) -> bool:
        """Whether ``box`` was last seen off the place it waits on (its change not confirmed or acted on yet)."""
        return box in self._away

    def acted_on(self, before_action: int, changes: Sequence[PlaceChange]) -> None:
        """Record ``changes`` as part of the symbolic state from before action ``before_action`` on."""
        for change in changes:
            self._overrides.append((before_action, change))
            self._away.pop(change.box, None)

    def observed_state(self, state: frozenset[str], changes: Sequence[PlaceChange]) -> frozenset[str]:
        """``state`` with every changed box's place replaced by the one seen (module docstring)."""
        facts = set(state)
        robot = self.scene.robot.name
        for change in changes:
            facts.discard(f"(on {change.box} {change.expected})")
            approach = {f for f in facts
                        if fact_predicate(f).startswith("moved-to") and change.box in fact_arguments(f)}
            if approach and f"(free {robot})" in facts:  # an approach to the box, abandoned: ready to move again
                facts -= approach
                facts.add(f"(ready-to-move {robot})")
            if change.observed == UNSUPPORTED:
                facts |= {f"(unobstructed {other} {change.box})" for other in self.boxes}
            elif any(b.name == change.observed for b in self.scene.bins):
                facts.add(f"(in {change.box} {change.observed})")
            else:
                facts.add(f"(on {change.box} {change.observed})")
        return frozenset(facts)

    # -- searching --------------------------------------------------------------------------------
    def resequence(self, state: frozenset[str], remaining: Sequence[str],
                   changes: Sequence[PlaceChange]) -> Resequenced:
        """The actions that reach the task's goals from ``state`` (the expected state before
        ``remaining``, the plan's actions still to run) with ``changes`` seen (module docstring)."""
        observed = self.observed_state(state, changes)
        unmet = sorted(self.task.goals - observed)
        reached = relaxed_reachable(self._task(observed, frozenset(unmet)))
        where = {change.box: change for change in changes}
        unreachable = {goal: self._why_unreachable(goal, where) for goal in unmet if goal not in reached}
        goals = frozenset(unmet) - set(unreachable)
        satisfied = tuple(sorted(goal for goal in self.task.goals if goal in observed and goal not in state))
        needed = {arg for goal in goals for arg in fact_arguments(goal) if arg in self.boxes}
        kept = [a for a in remaining if _box(a) is None or _box(a) in needed]
        actions, searched = (kept, []) if self._reaches(observed, kept, goals) else \
            self._search_subtasks(observed, kept, goals)
        dropped = tuple(a for a in remaining if a not in actions)
        return Resequenced(tuple(actions), unreachable, satisfied, tuple(sorted(searched)), dropped)

    def _task(self, initial: frozenset[str], goals: frozenset[str]) -> Task:
        task = Task(self.task.name, self.task.facts | initial, initial, goals, self.task.operators)
        task.boxes = frozenset(self.boxes)  # for `decompose`: the objects of a component are boxes
        return task

    def _why_unreachable(self, goal: str, where: Mapping[str, PlaceChange]) -> str:
        box = fact_arguments(goal)[0]
        if box in where:
            return f"no action moves {box} from {where[box].observed}"
        return "no action sequence reaches it from the observed state"

    def _reaches(self, state: frozenset[str], actions: Sequence[str], goals: frozenset[str]) -> bool:
        for action in actions:
            state = self._apply(state, action)
            if state is None:
                return False
        return goals <= state

    def _search_subtasks(self, observed: frozenset[str], kept: list[str], goals: frozenset[str]):
        """(the actions, the goals searched): each subtask keeps its planned actions where they reach its
        goals, and is searched again where not (in its planned actions' place, else at the end)."""
        found_for: dict[str, list[str]] = {}  # the first planned action of a subtask searched again -> its new actions
        dropped: set[str] = set()
        appended: list[str] = []
        searched: list[str] = []
        for subtask in decompose(self._task(observed, goals), observed):
            names = {op.name for op in subtask.operators}
            mine = [a for a in kept if a in names]
            if self._reaches(subtask.initial_state, mine, subtask.goals):
                continue
            found = breadth_first_search(subtask)
            if found is None:
                raise SimError(f"no action sequence reaches {sorted(subtask.goals)} from the observed state")
            searched += sorted(subtask.goals)
            dropped.update(mine)
            if mine:
                found_for[mine[0]] = [op.name for op in found]
            else:
                appended += [op.name for op in found]
        actions = [new for a in kept for new in found_for.get(a, [] if a in dropped else [a])] + appended
        if not self._reaches(observed, actions, goals):
            raise SimError("the subtasks searched again from the observed state do not reach the goals together")
        return actions, searched

def _box(action: str) -> str | None:
    arguments = fact_arguments(action)
    return arguments[1] if len(arguments) > 1 else None
