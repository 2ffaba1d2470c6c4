"""Errors of the symbolic layer. All derive from :class:`SymbolicError` (a ``ValueError``)."""

from __future__ import annotations

from ..errors import SydeboError


class SymbolicError(SydeboError):
    """Base class of the symbolic layer's errors."""


class PDDLError(SymbolicError):
    """Malformed or inconsistent PDDL. ``source`` is the file name (or ``<domain text>``/``<problem
    text>``), ``line`` the 1-based line of the offending token (None when it has no single place)."""

    def __init__(self, source: str, line: int | None, message: str) -> None:
        self.source, self.line, self.message = source, line, message
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {message}")


class UnreachableGoalError(SymbolicError):
    """Goal facts that no sequence of grounded operators can make true (not even with delete effects
    ignored). ``facts`` names them."""

    def __init__(self, source: str, facts: list[str]) -> None:
        self.source, self.facts = source, facts
        super().__init__(
            f"{source}: no operator achieves the goal fact(s) {', '.join(facts)} "
            "(unreachable from the initial state even ignoring delete effects)"
        )


class ProblemGenerationError(SymbolicError):
    """A scene that cannot be turned into a PDDL problem (e.g. a box the domain cannot move)."""
