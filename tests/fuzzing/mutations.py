"""Hypothesis strategies that corrupt YAML-like data (mappings, lists, scalars) and texts.

`mutated(base)` applies up to three mutations to a copy of ``base``: a value replaced by any YAML value
(wrong types, NaN, infinities, huge or negative numbers, strings, lists, mappings), a number nudged,
a key deleted, an unknown key added, a value copied from elsewhere in the document (duplicate names,
coinciding positions: overlaps), a list emptied or resized.
"""

from __future__ import annotations

import copy
from typing import Any

from hypothesis import strategies as st

Path_ = tuple  # a path into the data: keys and list indices

NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.sampled_from([0, -1, 1e-300, 1e300, -0.0]),
)
# Strings that trip file systems and parsers: a NUL, a name too long for a file, paths, YAML words.
AWKWARD_STRINGS = st.sampled_from(["", "\x00", "a\x00b", "x" * 300, "/", "..", "/tmp", "~", "-", "nan", ".inf", "yes",
                                   "null", "clutter", "box_0", "table_1", "bin_3", "red", "Box_0", "box 0", "(a)"])
SCALARS = st.one_of(st.none(), st.booleans(), NUMBERS, st.text(max_size=12), AWKWARD_STRINGS)
# How often each mutation is drawn: mostly the plausible mistakes (a number off, a value repeated).
KINDS = ["nudge"] * 4 + ["copy"] * 2 + ["replace"] * 2 + ["delete", "add_key", "resize"]
VALUES = st.recursive(SCALARS, lambda inner: st.lists(inner, max_size=4)
                      | st.dictionaries(st.text(max_size=8), inner, max_size=3), max_leaves=6)


def paths(data: Any, prefix: Path_ = ()) -> list[Path_]:
    """Every path into ``data``, the root first."""
    found = [prefix]
    if isinstance(data, dict):
        for key, value in data.items():
            found += paths(value, (*prefix, key))
    elif isinstance(data, list):
        for index, value in enumerate(data):
            found += paths(value, (*prefix, index))
    return found


def get(data: Any, path: Path_) -> Any:
    for part in path:
        data = data[part]
    return data


def put(data: Any, path: Path_, value: Any) -> Any:
    """``data`` with the value at ``path`` replaced (the root when ``path`` is empty)."""
    if not path:
        return value
    get(data, path[:-1])[path[-1]] = value
    return data


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# The paths each mutation applies to (the root is never replaced or deleted).
ELIGIBLE = {
    "nudge": lambda value: _is_number(value),
    "copy": lambda value: True,
    "replace": lambda value: True,
    "delete": lambda value: True,
    "add_key": lambda value: isinstance(value, dict),
    "resize": lambda value: isinstance(value, list),
}


@st.composite
def _mutate(draw, data: Any) -> Any:
    kind = draw(st.sampled_from(KINDS))
    everywhere = paths(data)
    eligible = [p for p in everywhere if (p or kind == "add_key") and ELIGIBLE[kind](get(data, p))]
    if not eligible:
        return data
    path = draw(st.sampled_from(eligible))
    target = get(data, path)
    if kind == "nudge":
        step = draw(st.sampled_from([1e-9, 1e-3, 0.05, 0.3, 2.0]))
        return put(data, path, target + draw(st.sampled_from([-1, 1])) * step)
    if kind == "copy":  # from a value of the same type: duplicate names, coinciding positions
        sources = [p for p in everywhere if type(get(data, p)) is type(target)]
        return put(data, path, copy.deepcopy(get(data, draw(st.sampled_from(sources)))))
    if kind == "delete":
        del get(data, path[:-1])[path[-1]]
        return data
    if kind == "add_key":
        target[draw(st.text(max_size=8))] = draw(VALUES)
        return data
    if kind == "resize":
        if target and draw(st.booleans()):
            target.pop(draw(st.integers(0, len(target) - 1)))
        else:
            target.append(copy.deepcopy(target[0]) if target else draw(VALUES))
        return data
    return put(data, path, draw(VALUES))


@st.composite
def mutated(draw, base: Any, max_mutations: int = 3) -> Any:
    """A deep copy of ``base`` with 0 to ``max_mutations`` mutations (0: ``base`` as it is)."""
    data = copy.deepcopy(base)
    for _ in range(draw(st.integers(0, max_mutations))):
        data = draw(_mutate(data))
    return data


@st.composite
def mutated_text(draw, text: str, alphabet: str = "()[]{}:,-'\"\n #&*!|>") -> str:
    """``text`` with a character deleted, inserted or a line dropped, once or twice."""
    for _ in range(draw(st.integers(1, 2))):
        kind = draw(st.sampled_from(["delete", "insert", "drop_line"]))
        if kind == "drop_line":
            lines = text.splitlines(keepends=True)
            if lines:
                del lines[draw(st.integers(0, len(lines) - 1))]
            text = "".join(lines)
            continue
        at = draw(st.integers(0, len(text)))
        if kind == "delete":
            text = text[:at] + text[at + 1:]
        else:
            text = text[:at] + draw(st.sampled_from(alphabet)) + text[at:]
    return text
