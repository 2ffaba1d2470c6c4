"""load_task: pyperplan parse + ground of files and text, and clear errors for bad PDDL."""

from __future__ import annotations

import pytest
from pyperplan.task import Task

from symbolic_helpers import PDDL_DIR
from sydebo.symbolic import GroundedTask, PDDLError, UnreachableGoalError, load_task

DOMAIN = PDDL_DIR / "fig4" / "domain.pddl"
PROBLEM = PDDL_DIR / "fig4" / "problem.pddl"
DOMAIN_TEXT = DOMAIN.read_text()
PROBLEM_TEXT = PROBLEM.read_text()


def line_of(text: str, fragment: str) -> int:
    """1-based line of the first occurrence of ``fragment`` in ``text``."""
    return text[: text.index(fragment)].count("\n") + 1


def test_files_and_text_ground_to_the_same_task():
    from_files = load_task(DOMAIN, PROBLEM)
    from_text = load_task(DOMAIN_TEXT, PROBLEM_TEXT)
    assert isinstance(from_files, Task) and isinstance(from_files, GroundedTask)
    assert from_files.facts == from_text.facts
    assert from_files.initial_state == from_text.initial_state
    assert sorted(op.name for op in from_files.operators) == sorted(op.name for op in from_text.operators)
    assert from_files.goals == frozenset({"(on a goal)", "(on c goal)"})
    assert from_files.boxes == {"a", "b", "c"}
    assert from_files.is_a("x", "robot") and not from_files.is_a("x", "box")
    assert from_files.source == str(PROBLEM)


def test_grounding_keeps_the_fluent_obstruction_facts():
    task = load_task(DOMAIN, PROBLEM)
    grasp_b = next(op for op in task.operators if op.name == "(grasp-top x b)")
    assert "(unobstructed a b)" in grasp_b.add_effects  # taking b away clears a
    assert "(unobstructed a b)" not in task.initial_state
    move_a = next(op for op in task.operators if op.name == "(move-to-object-top x a start)")
    assert {"(unobstructed a a)", "(unobstructed a b)", "(unobstructed a c)"} <= move_a.preconditions


@pytest.mark.parametrize(
    "old, new, anchor, message",
    [
        ("(on c start)", "(on c start", "(on c start", "missing '\\)': the list opened here is never closed"),
        ("    (ready-to-move x)", "    (ready-to-move x))", "    (ready-to-move x))", "extra '\\)': it closes the list opened at line"),
        ("aside - free_table", "aside - side_table", "aside - side_table", "unknown type 'side_table'"),
        ("(on b start)", "(on d start)", "(on d start)", "unknown object 'd'"),
        ("(on b start)", "(on b start x)", "(on b start x)", "predicate 'on' takes 2 arguments, got 3"),
        ("(on b start)", "(under b start)", "(under b start)", "unknown predicate 'under'"),
        ("(on b start)", "(on x start)", "(on x start)", "argument 1 of 'on': 'x' is a robot, expected a box"),
        ("(:domain object-sorting)", "(:domain sorting)", "(:domain sorting)", "problem is for domain 'sorting'"),
        ("(on a goal)\n", "(not (on b goal))\n", "(not (on b goal))", "'not' is not allowed in a precondition"),
        ("(:init", "(:initial", "(:initial", "unknown problem section ':initial'"),
        ("(on a goal)\n", "(on a goal)\n    ()\n", "    ()\n", "empty formula \\(\\): write \\(and\\) for none"),
    ],
)
def test_malformed_problem(old, new, anchor, message):
    text = PROBLEM_TEXT.replace(old, new, 1)
    with pytest.raises(PDDLError, match=message) as raised:
        load_task(DOMAIN, text)
    assert raised.value.source == "<problem text>"
    assert raised.value.line == line_of(text, anchor)
    assert str(raised.value).startswith(f"<problem text>:{raised.value.line}: ")


@pytest.mark.parametrize(
    "old, new, anchor, message",
    [
        ("(:requirements :strips :typing)", "(:requirements :strips :typing :adl)", "(:requirements", "unsupported requirement ':adl'"),
        ("(free ?r)\n      (ready-to-move ?r)\n      (on ?b ?t)", "(or (free ?r) (ready-to-move ?r))\n      (on ?b ?t)",
         "(or (free", "'or' is not allowed in a precondition"),
        ("(holding ?r ?b)\n      (ready-to-move ?r)\n    )", "(holding ?r ?q)\n      (ready-to-move ?r)\n    )",
         "(holding ?r ?q)", "unknown variable '\\?q'"),
        ("(on ?b - box ?t - table)", "(on ?b - crate ?t - table)", "(on ?b - crate", "unknown type 'crate'"),
        ("(moved-to-object-top ?r ?b)\n      (not (ready-to-move ?r))", "(moved-to-object-top ?r)\n      (not (ready-to-move ?r))",
         "(moved-to-object-top ?r)\n", "predicate 'moved-to-object-top' takes 2 arguments, got 1"),
        # type hierarchies pyperplan would loop on or crash over
        ("red_box black_box - box", "red_box black_box - box\n    box - red_box", "box - red_box",
         "the types form a cycle: box - red_box - box"),
        ("robot box table - object", "robot box table ?t - object", "robot box table ?t", "type '\\?t' must be a name"),
        ("robot box table - object", "object robot box table - object", "object robot", "'object' is the built-in root type"),
    ],
)
def test_malformed_domain(tmp_path, old, new, anchor, message):
    assert old in DOMAIN_TEXT
    text = DOMAIN_TEXT.replace(old, new, 1)
    path = tmp_path / "domain.pddl"
    path.write_text(text)
    with pytest.raises(PDDLError, match=message) as raised:
        load_task(path, PROBLEM)
    assert raised.value.source == str(path)
    assert raised.value.line == line_of(text, anchor)


def test_missing_file_and_empty_text():
    with pytest.raises(PDDLError, match="no such domain file"):
        load_task(PDDL_DIR / "nowhere.pddl", PROBLEM)
    with pytest.raises(PDDLError, match="empty input"):
        load_task(DOMAIN, "; only a comment, no (define ...)\n")


def test_goal_no_operator_achieves_is_named():
    # b is black: only move-to-free-table applies to it, so nothing puts it on the goal table.
    text = PROBLEM_TEXT.replace("(on c goal)", "(on c goal)\n    (on b goal)")
    with pytest.raises(UnreachableGoalError, match=r"no operator achieves the goal fact\(s\) \(on b goal\)") as raised:
        load_task(DOMAIN, text)
    assert raised.value.facts == ["(on b goal)"]


def test_paper_problem_files_load(clutter_task):
    for name in ("clutter", "conveyor", "fig4"):
        task = load_task(PDDL_DIR / name / "domain.pddl", PDDL_DIR / name / "problem.pddl")
        assert task.goals and task.operators
    hand_written = load_task(PDDL_DIR / "clutter" / "domain.pddl", PDDL_DIR / "clutter" / "problem.pddl")
    # Same domain as the scene's; the hand-written init lacks the authors' six obstruction facts.
    assert hand_written.facts == clutter_task.facts
    missing = {f for f in clutter_task.initial_state - hand_written.initial_state}
    assert missing == {"(unobstructed box_2 box_1)"}
