"""Actions (sydebo.query.actions): parsing, and the sketcher registry every action kind is dispatched by."""

from __future__ import annotations

import pytest

from sydebo.query import ACTIONS, ParsedAction, QueryError, sketcher
from sydebo.query.actions import SKETCHERS
from sydebo.query.draft import timed_step


def test_bad_actions_raise(clutter_query):
    world, robot_state = clutter_query.initial_state()
    for action in ["(fly iiwa box_3)", "grasp-top iiwa box_3", "(grasp-top iiwa box_99)"]:
        with pytest.raises(QueryError):
            clutter_query.expand(world, robot_state, [action])


def test_parse_reads_kind_box_place_and_grasp_mode():
    action = ParsedAction.parse("(move-to-object-side iiwa box_1 table_0)")
    assert (action.verb, action.kind, action.box, action.place, action.grasp_mode) == \
        ("move-to-object-side", "approach", "box_1", "table_0", "side")
    assert ParsedAction.parse("(release iiwa box_1 bin_0)").place == "bin_0"
    assert ParsedAction.parse("(grasp-top iiwa box_1)").place is None


def test_every_action_kind_has_one_sketcher():
    assert {kind for kind, _ in ACTIONS.values()} == set(SKETCHERS)
    with pytest.raises(ValueError, match="already has a sketcher"):
        sketcher("approach")(lambda query, draft: None)


def test_a_new_action_kind_is_a_verb_and_a_registered_sketcher(clutter_query, monkeypatch):
    def sketch_wave(query, draft):
        draft.steps.append(timed_step(query.config.timing, "wave", 0.5, "free", query.config.gripper.open_width))
        draft.finish = lambda tcp, t: (draft.world, False)

    monkeypatch.setitem(ACTIONS, "wave-at", ("wave", None))
    monkeypatch.setitem(SKETCHERS, "wave", sketch_wave)
    (child,) = clutter_query.expand(*clutter_query.initial_state(), ["(wave-at iiwa box_3)"])
    assert child.feasible and [(s.name, s.stationary) for s in child.segments] == [("wave", True)]
    assert child.end_time == pytest.approx(0.5)
