"""Helpers shared by the symbolic-layer tests (a uniquely named module, so that test files can import it
whatever other conftest.py files exist)."""

from __future__ import annotations

from pathlib import Path

PDDL_DIR = Path(__file__).resolve().parents[2] / "data" / "pddl"


def replay(task, names):
    """Apply operators by name from the initial state; fails on an inapplicable step. Returns the state."""
    by_name = {op.name: op for op in task.operators}
    state = task.initial_state
    for step, name in enumerate(names):
        assert name in by_name, f"step {step}: {name} is not an operator of the task"
        assert by_name[name].applicable(state), f"step {step}: {name} is not applicable"
        state = by_name[name].apply(state)
    return state
