"""Fuzzing PDDL: mutations of the project's domain and problem files (``data/pddl/*``): parentheses
dropped or added, tokens deleted, repeated or swapped for other names of the texts (unknown predicates,
wrong arities, unknown objects and types), lists repeated, lines dropped, an empty goal, domain and
problem swapped. Each pair grounds to a task that decomposes, or a `SymbolicError` says why."""

import re
from pathlib import Path

from hypothesis import given
from hypothesis import strategies as st

from sydebo.symbolic import GroundedTask, PDDLError, SymbolicError, decompose, load_task

from .harness import examples, outcome

PDDL_DIR = Path(__file__).resolve().parents[2] / "data" / "pddl"
PAIRS = [((folder / "domain.pddl").read_text(), (folder / "problem.pddl").read_text())
         for folder in sorted(PDDL_DIR.iterdir())]
TOKEN = re.compile(r"\s+|;[^\n]*|[()]|[^\s()]+")
NAMES = sorted({token for pair in PAIRS for text in pair for token in TOKEN.findall(text)
                if not token.isspace() and token not in "()" and not token.startswith(";")})
# How often each mutation is drawn: mostly names swapped (unknown or misused predicates, objects, types).
KINDS = ["swap"] * 4 + ["delete"] * 2 + ["drop_paren", "add_paren", "repeat", "repeat_list", "drop_line", "empty_goal"]
FORMULA_HEADS = ["and", "not", "or", "forall", "either", "=", "-", ":goal", ":init", ":action", ":typing", "object"]


def _list_span(tokens: list[str], start: int) -> int:
    """The index after the list that opens at ``tokens[start]`` (the end when it is never closed)."""
    depth = 0
    for index in range(start, len(tokens)):
        depth += {"(": 1, ")": -1}.get(tokens[index], 0)
        if depth == 0:
            return index + 1
    return len(tokens)


@st.composite
def mutated_pddl(draw, text: str) -> str:
    tokens = TOKEN.findall(text)
    for _ in range(draw(st.integers(1, 3))):
        code = [i for i, token in enumerate(tokens) if not token.isspace() and not token.startswith(";")]
        kind = draw(st.sampled_from(KINDS))
        at = code[draw(st.integers(1, len(code) - 2))]  # inside the definition: mostly mistakes of one part
        if kind == "drop_paren":
            parens = [i for i in code[1:-1] if tokens[i] in "()"]
            del tokens[parens[draw(st.integers(0, len(parens) - 1))]]
        elif kind == "add_paren":
            tokens.insert(at, draw(st.sampled_from(["(", ")", "()"])))
        elif kind == "delete":
            del tokens[at]
        elif kind == "repeat":
            tokens.insert(at, tokens[at] + " ")
        elif kind == "swap":
            tokens[at] = draw(st.sampled_from(NAMES + FORMULA_HEADS) | st.from_regex(r"\??[a-z][a-z0-9_-]{0,6}", fullmatch=True))
        elif kind == "repeat_list" and tokens[at] == "(":
            tokens[at:at] = tokens[at:_list_span(tokens, at)] + [" "]
        elif kind == "drop_line":
            lines = "".join(tokens).splitlines(keepends=True)
            del lines[draw(st.integers(0, len(lines) - 1))]
            tokens = TOKEN.findall("".join(lines))
        elif kind == "empty_goal" and ":goal" in tokens:
            start = tokens.index(":goal") - 1
            tokens[start:_list_span(tokens, start)] = ["(:goal (and))"]
    return "".join(tokens)


@st.composite
def pddl_pairs(draw) -> tuple[str, str]:
    domain, problem = draw(st.sampled_from(PAIRS))
    which = draw(st.sampled_from(["domain", "problem", "both", "neither", "swapped"]))
    if which == "swapped":
        return problem, domain
    if which in ("domain", "both"):
        domain = draw(mutated_pddl(domain))
    if which in ("problem", "both"):
        problem = draw(mutated_pddl(problem))
    return domain, problem


@given(pddl_pairs())
@examples(600)
def test_pddl_texts_ground_or_say_where(pair):
    task = outcome("pddl", load_task, *pair)
    assert isinstance(task, (GroundedTask, SymbolicError)), task
    if isinstance(task, PDDLError):
        assert task.source in ("<domain text>", "<problem text>", "<domain text> + <problem text>"), task
        assert task.line is None or 1 <= task.line <= max(text.count("\n") + 1 for text in pair), task
    if isinstance(task, GroundedTask):
        assert isinstance(outcome(None, decompose, task), (list, SymbolicError))
