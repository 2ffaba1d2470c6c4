"""Scene -> PDDL: the domain rendered for the scene's boxes and a problem whose obstructions come from
geometry (:mod:`sydebo.symbolic.obstruction`) and whose goals come from the scene's sorting rule.

Goals. Each colour lists its destinations (``Scene.sorting``). A box with an explicit ``target`` goes
there; the others take their colour's destinations in turn (round robin), in the order the boxes come
to the robot: along the belt, downstream first; on a table, by name (``box_2`` before ``box_10``).
Boxes that must be pushed (too large to grasp) only take destinations the robot can reach, and keep a
turn of their own. An empty list means no goal: in clutter the black boxes are moved only when in the
way. On the paper's scenes this reproduces the authors' goals (notes §1.2, §1.3).
"""

from __future__ import annotations

import hashlib
import tempfile
from dataclasses import dataclass
from itertools import cycle
from pathlib import Path
from typing import Iterator

import numpy as np

from sydebo.scenes import Box, Scene
from sydebo.symbolic.domains import SORTING_BOX_TYPES, conveyor_domain, sorting_domain
from sydebo.symbolic.errors import ProblemGenerationError
from sydebo.symbolic.naming import natural_key
from sydebo.symbolic.obstruction import ApproachModel, obstructions
from sydebo.symbolic.task import GroundedTask, load_task


@dataclass(frozen=True)
class SymbolicProblem:
    """A scene's PDDL: ``domain_text``, ``problem_text``, and what went into them (``goals`` as fact
    strings, ``obstructions`` as (a, b) pairs meaning b obstructs a)."""

    scene_name: str
    domain_text: str
    problem_text: str
    goals: tuple[str, ...]
    obstructions: frozenset[tuple[str, str]]

    @property
    def domain_file(self) -> Path:
        """The domain as a file, for tools that want one: written once, named by its content, in the
        system temporary directory."""
        return _write_once(self.domain_text, "domain")

    @property
    def problem_file(self) -> Path:
        return _write_once(self.problem_text, "problem")

    def load(self) -> GroundedTask:
        """Parse and ground with pyperplan (:func:`~sydebo.symbolic.task.load_task`)."""
        return load_task(self.domain_text, self.problem_text)


def _write_once(text: str, kind: str) -> Path:
    digest = hashlib.sha256(text.encode()).hexdigest()[:20]
    folder = Path(tempfile.gettempdir()) / "sydebo-pddl"
    folder.mkdir(exist_ok=True)
    path = folder / f"{kind}-{digest}.pddl"
    if not path.exists():
        with tempfile.NamedTemporaryFile("w", dir=folder, suffix=".tmp", delete=False, encoding="utf-8") as partial:
            partial.write(text)
        Path(partial.name).replace(path)  # atomic: concurrent writers of the same text are harmless
    return path


def arrival_order(scene: Scene) -> list[Box]:
    """Boxes in the order they come to the robot: downstream first on a belt, else by name."""
    if scene.belt is None or not np.any(scene.belt.velocity[:2]):
        return sorted(scene.boxes, key=lambda box: natural_key(box.name))
    downstream = np.array(scene.belt.velocity[:2]) / np.linalg.norm(scene.belt.velocity[:2])
    return sorted(scene.boxes, key=lambda box: (-float(np.dot(box.position[:2], downstream)), natural_key(box.name)))


def destinations(scene: Scene, model: ApproachModel = ApproachModel()) -> dict[str, str]:
    """Box name -> destination (table or bin) for every box that has a goal (module docstring)."""
    reachable = {bin_.name for bin_ in scene.bins if scene.is_reachable(bin_)} | {t.name for t in scene.tables}
    turns: dict[tuple[str, bool], Iterator[str]] = {}
    chosen = {}
    for box in arrival_order(scene):
        pushed = not scene.graspable(box, model.open_width)
        if box.target is not None:
            if pushed and box.target not in reachable:
                raise ProblemGenerationError(f"{box.name} must be pushed, but its target {box.target} is out of reach")
            chosen[box.name] = box.target
            continue
        options = [d for d in scene.sorting.get(box.colour, ()) if d in reachable or not pushed]
        if not options:
            if pushed and scene.sorting.get(box.colour):
                raise ProblemGenerationError(f"{box.name} must be pushed, but no {box.colour} destination is reachable")
            continue
        turn = turns.setdefault((box.colour, pushed), cycle(options))
        chosen[box.name] = next(turn)
    return chosen


def problem_from_scene(scene: Scene, model: ApproachModel = ApproachModel()) -> SymbolicProblem:
    """The scene's domain and problem (see the module docstring and :mod:`.obstruction`)."""
    blocked = obstructions(scene, model)
    goals_by_box = destinations(scene, model)
    robot = scene.robot.name
    names = [box.name for box in _natural(scene)]

    if scene.scenario == "sorting":
        box_types = [(box.name, _sorting_type(scene, box, model)) for box in _natural(scene)]
        domain_text, domain_name = sorting_domain(box_types), "object-sorting"
        roles = {"init": "init_table", "goal": "goal_table", "free": "free_table"}
        objects = {robot: "robot", **{t.name: roles[t.role] for t in scene.tables if t.role in roles}}
        goal_facts = [f"(on {box} {place})" for box, place in _in_name_order(goals_by_box)]
    else:
        box_types = [(box.name, _conveyor_type(scene, box, model)) for box in _natural(scene)]
        domain_text, domain_name = conveyor_domain(box_types), "conveyor-belt-sorting"
        objects = {robot: "robot", scene.belt.name: "conveyor_belt"}
        objects.update({b.name: "normal_bin" if scene.is_reachable(b) else "far_bin" for b in scene.bins})
        goal_facts = [f"(in {box} {place})" for box, place in _in_name_order(goals_by_box)]

    init = [f"(free {robot})", f"(ready-to-move {robot})"]
    init += [f"(on {box.name} {scene.support_of(box).name})" for box in _natural(scene)]
    init += [f"(unobstructed {a} {b})" for a in names for b in names if (a, b) not in blocked]
    problem_text = _render_problem(scene.name, domain_name, objects, init, goal_facts, blocked)
    return SymbolicProblem(scene.name, domain_text, problem_text, tuple(goal_facts), blocked)


def _natural(scene: Scene) -> list[Box]:
    return sorted(scene.boxes, key=lambda box: natural_key(box.name))


def _in_name_order(goals_by_box: dict[str, str]) -> list[tuple[str, str]]:
    return sorted(goals_by_box.items(), key=lambda item: natural_key(item[0]))


def _sorting_type(scene: Scene, box: Box, model: ApproachModel) -> str:
    if not scene.graspable(box, model.open_width):
        raise ProblemGenerationError(
            f"scene {scene.name!r}: {box.name} ({box.size[0]} x {box.size[1]} m) does not fit the open gripper, "
            "and the clutter domain has no push"
        )
    return SORTING_BOX_TYPES[box.colour]


def _conveyor_type(scene: Scene, box: Box, model: ApproachModel) -> str:
    return SORTING_BOX_TYPES[box.colour] if scene.graspable(box, model.open_width) else "large_box"


def _render_problem(
    name: str,
    domain_name: str,
    objects: dict[str, str],
    init: list[str],
    goals: list[str],
    blocked: frozenset[tuple[str, str]],
) -> str:
    by_type: dict[str, list[str]] = {}
    for obj, type_ in objects.items():
        by_type.setdefault(type_, []).append(obj)
    listing = "".join(f"    {' '.join(objs)} - {type_}\n" for type_, objs in by_type.items())
    blocked_note = ", ".join(f"{a} by {b}" for a, b in sorted(blocked, key=lambda p: (natural_key(p[0]), natural_key(p[1]))))
    return (
        f"; Generated by sydebo.symbolic.problem_from_scene from scene {name!r}.\n"
        f"; Obstructed (from geometry): {blocked_note or 'none'}.\n"
        f"(define (problem {_pddl_name(name)})\n"
        f"  (:domain {domain_name})\n"
        f"  (:objects\n{listing}  )\n"
        f"  (:init\n{''.join(f'    {fact}{chr(10)}' for fact in init)}  )\n"
        f"  (:goal (and\n{''.join(f'    {fact}{chr(10)}' for fact in goals)}  ))\n"
        ")\n"
    )


def _pddl_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in name) or "scene"
