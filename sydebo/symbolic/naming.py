"""Name ordering shared by problem generation and subtask ranking."""

from __future__ import annotations

import re


def natural_key(name: str) -> tuple[int | str, ...]:
    """Sort key that orders embedded numbers by value: ``box_2`` < ``box_10`` (the authors' ranking
    read one digit, so box_10 sorted as 1)."""
    return tuple(int(part) if part.isdigit() else part for part in re.split(r"(\d+)", name))
