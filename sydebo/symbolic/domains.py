"""The two PDDL domains (object sorting in clutter, conveyor-belt sorting), rendered for a set of boxes.

Typed STRIPS, as pyperplan reads it. STRIPS has no universal quantifier, yet reaching a box needs
"no box obstructs it" and grasping a box must clear it from every other box's way. Like the authors'
domains (notes §1.2/§1.3) we therefore list the boxes as domain constants and spell these out:
``move-to-object-*`` (and ``move-to-push``) require ``(unobstructed ?b box_k)`` for every box k, and
``grasp-*`` (and ``push``) add ``(unobstructed box_k ?b)`` for every k. Because an action adds them, the
``unobstructed`` predicate is fluent, so pyperplan's grounding keeps its facts (it drops only predicates
no action changes) and they can become true when the obstructing box is taken away. The domain text is
thus a function of the box list; ``data/pddl/*/domain.pddl`` are its renderings for the paper's scenes.

Semantics follow the paper's Table I and the authors' domains, with their defects fixed:

* ``move-to-push`` takes the robot out of ``ready-to-move`` (the authors' left it true) and keeps
  ``free`` (the gripper holds nothing while it pushes, Table I: Push requires Free); ``push`` makes it
  ready again and, like a grasp, clears the pushed box from every other box's way.
* Every delete effect is also a precondition (``release`` requires ``holding``, as Table I says; the
  authors' only required the move). Planners that translate to SAS+ (Fast Downward) would otherwise
  need conditional effects.
* Top and side approaches are distinct down to the grasp (``grasp-top`` after ``move-to-object-top``,
  Table I's Grasp-Top), so the action names say which grasp the trajectory layer must plan.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

APPROACHES = ("top", "side")

BoxDeclaration = tuple[str, str]  # (name, PDDL type)


@dataclass(frozen=True)
class ActionSchema:
    """One PDDL action: typed parameters, a conjunctive precondition, add and delete effects."""

    name: str
    parameters: tuple[tuple[str, str], ...]
    precondition: tuple[str, ...]
    add: tuple[str, ...] = ()
    delete: tuple[str, ...] = ()

    def render(self) -> str:
        parameters = " ".join(f"{var} - {type_}" for var, type_ in self.parameters)
        effects = [*self.add, *(f"(not {atom})" for atom in self.delete)]
        return (
            f"  (:action {self.name}\n"
            f"    :parameters ({parameters})\n"
            f"    :precondition (and\n{_lines(self.precondition)}    )\n"
            f"    :effect (and\n{_lines(effects)}    ))\n"
        )


def _lines(atoms: Sequence[str]) -> str:
    return "".join(f"      {atom}\n" for atom in atoms)


def _reachable(box_var: str, boxes: Sequence[BoxDeclaration]) -> tuple[str, ...]:
    """The box ``box_var`` is obstructed by no box."""
    return tuple(f"(unobstructed {box_var} {name})" for name, _ in boxes)


def _cleared(box_var: str, boxes: Sequence[BoxDeclaration]) -> tuple[str, ...]:
    """The box ``box_var`` obstructs no box any more."""
    return tuple(f"(unobstructed {name} {box_var})" for name, _ in boxes)


def _approach_and_grasp(
    box_type: str, support: tuple[str, str], boxes: Sequence[BoxDeclaration]
) -> list[ActionSchema]:
    """``move-to-object-{top,side}`` (lifts the box's ``on`` fact: it is about to leave its support)
    and the matching ``grasp-{top,side}``; shared by both domains."""
    support_var, support_type = support
    actions = []
    for approach in APPROACHES:
        at_object = f"(moved-to-object-{approach} ?r ?b)"
        actions.append(
            ActionSchema(
                name=f"move-to-object-{approach}",
                parameters=(("?r", "robot"), ("?b", box_type), (support_var, support_type)),
                precondition=("(free ?r)", "(ready-to-move ?r)", f"(on ?b {support_var})", *_reachable("?b", boxes)),
                add=(at_object,),
                delete=("(ready-to-move ?r)", f"(on ?b {support_var})"),
            )
        )
        actions.append(
            ActionSchema(
                name=f"grasp-{approach}",
                parameters=(("?r", "robot"), ("?b", box_type)),
                precondition=("(free ?r)", at_object),
                add=("(holding ?r ?b)", "(ready-to-move ?r)", *_cleared("?b", boxes)),
                delete=("(free ?r)", at_object),
            )
        )
    return actions


def _render_domain(
    name: str,
    types: Sequence[str],
    boxes: Sequence[BoxDeclaration],
    predicates: Sequence[str],
    actions: Sequence[ActionSchema],
    comment: str,
) -> str:
    by_type: dict[str, list[str]] = {}
    for box, type_ in boxes:
        by_type.setdefault(type_, []).append(box)
    constants = "".join(f"    {' '.join(names)} - {type_}\n" for type_, names in by_type.items())
    return (
        f"; {comment}\n"
        "; Rendered by sydebo.symbolic.domains for the boxes listed as constants; do not edit by hand.\n"
        f"(define (domain {name})\n"
        "  (:requirements :strips :typing)\n"
        f"  (:types\n{''.join(f'    {line}{chr(10)}' for line in types)}  )\n"
        f"  (:constants\n{constants}  )\n"
        f"  (:predicates\n{''.join(f'    {p}{chr(10)}' for p in predicates)}  )\n"
        + "".join(action.render() for action in actions)
        + ")\n"
    )


_COMMON_PREDICATES = (
    "(free ?r - robot)",
    "(ready-to-move ?r - robot)",
    "(holding ?r - robot ?b - box)",
    "(moved-to-object-top ?r - robot ?b - box)",
    "(moved-to-object-side ?r - robot ?b - box)",
    "(unobstructed ?b1 - box ?b2 - box)",
)

SORTING_BOX_TYPES = {"red": "red_box", "black": "black_box"}


def sorting_domain(boxes: Sequence[BoxDeclaration]) -> str:
    """Object sorting in clutter (paper Sec. V-A): red boxes go to a goal table, black ones that are in
    the way to a free table. ``boxes``: (name, ``red_box`` | ``black_box``)."""
    placements = [
        ActionSchema(
            name=f"move-to-{role}-table",
            parameters=(("?r", "robot"), ("?b", box_type), ("?t", f"{role}_table")),
            precondition=("(holding ?r ?b)", "(ready-to-move ?r)"),
            add=("(moved-to-table ?r ?b ?t)",),
            delete=("(ready-to-move ?r)",),
        )
        for role, box_type in (("goal", "red_box"), ("free", "black_box"))
    ]
    release = ActionSchema(
        name="release",
        parameters=(("?r", "robot"), ("?b", "box"), ("?t", "table")),
        precondition=("(holding ?r ?b)", "(moved-to-table ?r ?b ?t)"),
        add=("(free ?r)", "(ready-to-move ?r)", "(on ?b ?t)"),
        delete=("(holding ?r ?b)", "(moved-to-table ?r ?b ?t)"),
    )
    return _render_domain(
        "object-sorting",
        types=("robot box table - object", "red_box black_box - box", "init_table goal_table free_table - table"),
        boxes=boxes,
        predicates=(
            *_COMMON_PREDICATES,
            "(moved-to-table ?r - robot ?b - box ?t - table)",
            "(on ?b - box ?t - table)",
        ),
        actions=[*_approach_and_grasp("box", ("?t", "init_table"), boxes), *placements, release],
        comment="Object sorting in clutter (SyDeBO, Sec. V-A).",
    )


def conveyor_domain(boxes: Sequence[BoxDeclaration]) -> str:
    """Conveyor-belt sorting (paper Sec. V-B): small boxes are grasped off the belt and released into a
    reachable bin or thrown into a far one; large boxes are pushed into a reachable bin. ``boxes``:
    (name, ``red_box`` | ``black_box`` | ``large_box``)."""
    belt = ("?cb", "conveyor_belt")
    actions = [
        *_approach_and_grasp("normal_box", belt, boxes),
        ActionSchema(
            name="move-to-bin",
            parameters=(("?r", "robot"), ("?b", "normal_box"), ("?bin", "normal_bin")),
            precondition=("(holding ?r ?b)", "(ready-to-move ?r)"),
            add=("(moved-to-bin ?r ?b ?bin)",),
            delete=("(ready-to-move ?r)",),
        ),
        ActionSchema(
            name="release",
            parameters=(("?r", "robot"), ("?b", "normal_box"), ("?bin", "normal_bin")),
            precondition=("(holding ?r ?b)", "(moved-to-bin ?r ?b ?bin)"),
            add=("(free ?r)", "(ready-to-move ?r)", "(in ?b ?bin)"),
            delete=("(holding ?r ?b)", "(moved-to-bin ?r ?b ?bin)"),
        ),
        # One action for the swing and the release: the far bin has no reachable drop-off pose.
        ActionSchema(
            name="throw",
            parameters=(("?r", "robot"), ("?b", "normal_box"), ("?bin", "far_bin")),
            precondition=("(holding ?r ?b)", "(ready-to-move ?r)"),
            add=("(free ?r)", "(in ?b ?bin)"),
            delete=("(holding ?r ?b)",),
        ),
        ActionSchema(
            name="move-to-push",
            parameters=(("?r", "robot"), ("?b", "large_box"), ("?bin", "normal_bin"), belt),
            precondition=("(free ?r)", "(ready-to-move ?r)", "(on ?b ?cb)", *_reachable("?b", boxes)),
            add=("(moved-to-push ?r ?b ?bin)",),
            delete=("(ready-to-move ?r)", "(on ?b ?cb)"),
        ),
        ActionSchema(
            name="push",
            parameters=(("?r", "robot"), ("?b", "large_box"), ("?bin", "normal_bin")),
            precondition=("(free ?r)", "(moved-to-push ?r ?b ?bin)"),
            add=("(in ?b ?bin)", "(ready-to-move ?r)", *_cleared("?b", boxes)),
            delete=("(moved-to-push ?r ?b ?bin)",),
        ),
    ]
    return _render_domain(
        "conveyor-belt-sorting",
        types=(
            "robot box bin conveyor_belt - object",
            "normal_box large_box - box",
            "red_box black_box - normal_box",
            "normal_bin far_bin - bin",
        ),
        boxes=boxes,
        predicates=(
            *_COMMON_PREDICATES,
            "(moved-to-bin ?r - robot ?b - box ?bin - bin)",
            "(moved-to-push ?r - robot ?b - box ?bin - bin)",
            "(on ?b - box ?cb - conveyor_belt)",
            "(in ?b - box ?bin - bin)",
        ),
        actions=actions,
        comment="Conveyor-belt sorting (SyDeBO, Sec. V-B).",
    )
