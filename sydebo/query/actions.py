"""Ground actions as the query reads them: the verb table, `ParsedAction`, the scene objects an action
names, and the sketcher registry.

A verb names an action *kind* (what the arm does: approach a box, grasp it, carry it to a table or a bin,
release it, throw it, move to a push, push) and, for approaches and grasps, the grasp mode. Every kind has
one sketcher, ``function(query, draft)``, that lays out the action's waypoints and timing
(`sydebo.query.sketch` registers the built-in ones with :func:`sketcher`). A new action kind is a verb
entry in ``ACTIONS`` and a function registered for its kind.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from sydebo.errors import SydeboError
from sydebo.scenes import Bin, Scene, Table


class QueryError(SydeboError):
    """A request the query cannot interpret: unknown action verb or arguments, unknown box or place."""


# verb -> (kind, grasp mode). Arguments are always (robot, box, [place, ...]).
ACTIONS: dict[str, tuple[str, str | None]] = {
    "move-to-object-top": ("approach", "top"),
    "move-to-object-side": ("approach", "side"),
    "grasp-top": ("grasp", "top"),
    "grasp-side": ("grasp", "side"),
    "move-to-goal-table": ("table", None),
    "move-to-free-table": ("table", None),
    "move-to-bin": ("bin", None),
    "release": ("release", None),
    "throw": ("throw", None),
    "move-to-push": ("pre-push", None),
    "push": ("push", None),
}

# kind -> its sketcher(query, draft), which appends the action's steps to the draft (or fails it).
SKETCHERS: dict[str, Callable] = {}


def sketcher(kind: str) -> Callable[[Callable], Callable]:
    """Decorator: register ``function(query, draft)`` as the sketcher of the actions of ``kind``."""

    def register(function: Callable) -> Callable:
        if kind in SKETCHERS:
            raise ValueError(f"action kind {kind!r} already has a sketcher: {SKETCHERS[kind].__qualname__}")
        SKETCHERS[kind] = function
        return function

    return register


@dataclasses.dataclass(frozen=True)
class ParsedAction:
    """A ground action ``(verb robot box [place ...])`` and what the query reads from it."""

    name: str
    verb: str
    kind: str
    box: str
    place: str | None
    grasp_mode: str | None

    @staticmethod
    def parse(action) -> "ParsedAction":
        """From a pyperplan operator or its name, e.g. ``"(move-to-free-table iiwa box_3 table_2)"``."""
        name = getattr(action, "name", action)
        if not isinstance(name, str) or not (name.startswith("(") and name.endswith(")")):
            raise QueryError(f"expected an action like '(grasp-top iiwa box_3)', got {name!r}")
        verb, *args = name[1:-1].split()
        if verb not in ACTIONS:
            raise QueryError(f"{name}: unknown action {verb!r}; known: {sorted(ACTIONS)}")
        kind, grasp_mode = ACTIONS[verb]
        if len(args) < 2:
            raise QueryError(f"{name}: expected (robot box ...) arguments")
        return ParsedAction(name, verb, kind, args[1], args[2] if len(args) > 2 else None, grasp_mode)


def find_table(scene: Scene, name: str | None) -> Table:
    """The scene's table called ``name`` (an action's place argument)."""
    for table in scene.tables:
        if table.name == name:
            return table
    raise QueryError(f"scene {scene.name!r} has no table {name!r}")


def find_bin(scene: Scene, name: str | None) -> Bin:
    """The scene's bin called ``name`` (an action's place argument)."""
    for bin_ in scene.bins:
        if bin_.name == name:
            return bin_
    raise QueryError(f"scene {scene.name!r} has no bin {name!r}")
