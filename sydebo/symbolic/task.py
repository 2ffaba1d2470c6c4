"""Loading a PDDL domain and problem into a grounded task: checked here, parsed and grounded by pyperplan.

pyperplan's own parser reports errors without a place, so before handing the text over we read it
into s-expressions that remember their lines and check what pyperplan would trip over or silently
accept: balanced parentheses, the typed-STRIPS subset (no ``or``/``forall``/negative preconditions),
declared types, predicates and their arities, known objects in ``:init`` and ``:goal`` with fitting
types. After grounding, a goal fact that is false initially and that no operator adds is reported by
name. Errors are :class:`~sydebo.symbolic.errors.PDDLError` (file, line, what is wrong) and
:class:`~sydebo.symbolic.errors.UnreachableGoalError`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Union

from pyperplan.grounding import ground
from pyperplan.pddl.errors import ParseError
from pyperplan.pddl.parser import Parser
from pyperplan.pddl.tree_visitor import SemanticError
from pyperplan.task import Task

from sydebo.datafiles import is_file
from sydebo.symbolic.errors import PDDLError, UnreachableGoalError

SUPPORTED_REQUIREMENTS = frozenset({":strips", ":typing"})
# Formula heads outside typed STRIPS (pyperplan rejects or misreads them).
UNSUPPORTED_HEADS = frozenset({"or", "not", "imply", "exists", "forall", "when", "=", "either"})
ROOT_TYPE = "object"


# --------------------------------------------------------------------------------------------
# S-expressions with line numbers
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Atom:
    text: str
    line: int


@dataclass
class SList:
    items: list["SExpr"]
    line: int
    indent: int = 0  # indentation of the line the list starts on
    leads_line: bool = False  # whether its '(' is the first token on that line
    # First later line where a child starts no deeper than this list's line: in indented PDDL the
    # list was then meant to be closed before that child.
    suspect_child_line: int | None = None

    def head(self) -> str | None:
        return self.items[0].text if self.items and isinstance(self.items[0], Atom) else None


SExpr = Union[Atom, SList]

_TOKEN = re.compile(r"[()]|[^\s()]+")


def read_sexpr(text: str, source: str) -> SList:
    """The single top-level list in ``text`` (comments start with ``;``; names are case-insensitive).

    Unbalanced parentheses are reported where the indentation says they went wrong: a list whose
    contents continue at its own indentation lacks its ')'; a ')' after which lines stay indented as
    the contents of the list it closed is one too many.
    """
    stack: list[SList] = []
    result: SList | None = None
    last_closed: tuple[SList, int] | None = None  # the list closed most recently and the line of its ')'
    early_close: tuple[int, int] | None = None  # (line of a ')' that closed too early, line of its list)
    for number, line in enumerate(text.splitlines(), start=1):
        code = line.split(";", 1)[0]
        indent = len(code) - len(code.lstrip())
        for match in _TOKEN.finditer(code):
            token, column = match.group(), match.start()
            if result is not None or (token == ")" and not stack):
                if early_close is not None:
                    close_line, list_line = early_close
                    raise PDDLError(
                        source, close_line, f"extra ')': it closes the list opened at line {list_line}, "
                        "but the lines after it are indented as that list's contents"
                    )
                if result is not None:
                    raise PDDLError(source, number, f"unexpected {token!r} after the end of the definition")
                raise PDDLError(source, number, "unbalanced ')': no list is open")
            if token == "(":
                if stack:
                    parent = stack[-1]
                    if parent.suspect_child_line is None and number > parent.line and column <= parent.indent:
                        parent.suspect_child_line = number
                    if (
                        early_close is None and last_closed is not None and column == indent
                        and last_closed[0].leads_line and parent.items and parent.items[-1] is last_closed[0]
                        and column > last_closed[0].indent
                    ):
                        early_close = (last_closed[1], last_closed[0].line)
                stack.append(SList([], number, indent, leads_line=column == indent))
            elif token == ")":
                closed = stack.pop()
                last_closed = (closed, number)
                if stack:
                    stack[-1].items.append(closed)
                else:
                    result = closed
            elif not stack:
                raise PDDLError(source, number, f"unexpected {token!r} outside the definition")
            else:
                stack[-1].items.append(Atom(token.lower(), number))
    if stack:
        raise PDDLError(source, _likely_unclosed(stack), "missing ')': the list opened here is never closed")
    if result is None:
        raise PDDLError(source, None, "empty input: expected (define ...)")
    return result


def _likely_unclosed(open_lists: list[SList]) -> int:
    """Line of the list most likely missing its ')': the last one whose indentation says so, else the
    outermost open one. (A missing ')' lets later ')' close the wrong lists, so the lists still open at
    the end are outer ones; the culprit shows as a list with a child indented like a sibling.)"""
    suspects: list[SList] = []
    pending = list(open_lists)
    while pending:
        expr = pending.pop()
        if expr.suspect_child_line is not None:
            suspects.append(expr)
        pending.extend(item for item in expr.items if isinstance(item, SList))
    if suspects:
        return max(suspects, key=lambda expr: expr.line).line
    return open_lists[0].line


# --------------------------------------------------------------------------------------------
# Checking the typed-STRIPS subset
# --------------------------------------------------------------------------------------------
@dataclass
class DomainInfo:
    """What the problem check needs to know about a domain."""

    name: str
    types: dict[str, str] = field(default_factory=dict)  # type -> parent
    constants: dict[str, str] = field(default_factory=dict)  # name -> type
    predicates: dict[str, list[str]] = field(default_factory=dict)  # name -> parameter types

    def is_subtype(self, type_: str, ancestor: str) -> bool:
        return is_subtype(self.types, type_, ancestor)


def is_subtype(type_parents: dict[str, str], type_: str, ancestor: str) -> bool:
    """Whether ``type_`` is ``ancestor`` or descends from it (undeclared parents are ``object``)."""
    while type_ != ancestor:
        if type_ == ROOT_TYPE:
            return False
        type_ = type_parents.get(type_, ROOT_TYPE)
    return True


class _Checker:
    """Shared helpers; ``source`` names the text in error messages."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, where: SExpr | int | None, message: str) -> PDDLError:
        line = where if isinstance(where, int) or where is None else where.line
        return PDDLError(self.source, line, message)

    def atom(self, expr: SExpr, what: str) -> str:
        if not isinstance(expr, Atom):
            raise self.fail(expr, f"expected {what}, found a list")
        return expr.text

    def slist(self, expr: SExpr, what: str) -> SList:
        if not isinstance(expr, SList):
            raise self.fail(expr, f"expected {what}, found {expr.text!r}")
        return expr

    def header(self, root: SList, kind: str) -> tuple[str, list[SExpr]]:
        """Check ``(define (<kind> NAME) ...)``; return NAME and the sections."""
        if root.head() != "define" or len(root.items) < 2:
            raise self.fail(root, f"expected (define ({kind} NAME) ...)")
        name_list = self.slist(root.items[1], f"({kind} NAME)")
        if name_list.head() != kind or len(name_list.items) != 2:
            raise self.fail(name_list, f"expected ({kind} NAME) after define")
        return self.atom(name_list.items[1], f"the {kind} name"), root.items[2:]

    def typed_names(self, items: list[SExpr], known_types: dict[str, str] | None) -> Iterator[tuple[Atom, str]]:
        """``a b - t c`` -> (a, t), (b, t), (c, object); types are checked against ``known_types``."""
        pending: list[Atom] = []
        index = 0
        while index < len(items):
            item = items[index]
            if isinstance(item, Atom) and item.text == "-":
                if index + 1 >= len(items):
                    raise self.fail(item, "'-' must be followed by a type")
                type_item = items[index + 1]
                if isinstance(type_item, SList):
                    raise self.fail(type_item, "(either ...) types are not supported (typed STRIPS only)")
                if not pending:
                    raise self.fail(item, "'-' without names before it")
                self.check_type(type_item, known_types)
                yield from ((name, type_item.text) for name in pending)
                pending = []
                index += 2
                continue
            pending.append(Atom(self.atom(item, "a name"), item.line))
            index += 1
        yield from ((name, ROOT_TYPE) for name in pending)

    def check_type(self, type_item: Atom, known_types: dict[str, str] | None) -> None:
        if known_types is not None and type_item.text != ROOT_TYPE and type_item.text not in known_types:
            raise self.fail(type_item, f"unknown type {type_item.text!r}")

    def requirements(self, section: SList) -> None:
        for item in section.items[1:]:
            requirement = self.atom(item, "a requirement")
            if requirement not in SUPPORTED_REQUIREMENTS:
                raise self.fail(
                    item, f"unsupported requirement {requirement!r}: pyperplan reads typed STRIPS "
                    f"({', '.join(sorted(SUPPORTED_REQUIREMENTS))})"
                )

    def conjunction(self, formula: SExpr, allow_negation: bool) -> Iterator[SList]:
        """The atoms of an atom, ``(and ...)`` or (in effects) ``(not atom)``."""
        formula = self.slist(formula, "a formula")
        if not formula.items:  # pyperplan fails on it without a place
            raise self.fail(formula, "empty formula (): write (and) for none")
        head = formula.head()
        if head == "and":
            for part in formula.items[1:]:
                yield from self.conjunction(part, allow_negation)
        elif head == "not" and allow_negation:
            if len(formula.items) != 2:
                raise self.fail(formula, "(not ...) takes exactly one atom")
            yield self.slist(formula.items[1], "an atom")
        elif head in UNSUPPORTED_HEADS:
            place = "an effect" if allow_negation else "a precondition"
            raise self.fail(formula, f"{head!r} is not allowed in {place} (typed STRIPS only)")
        else:
            yield formula


class _DomainChecker(_Checker):
    def check(self, root: SList) -> DomainInfo:
        name, sections = self.header(root, "domain")
        info = DomainInfo(name)
        for section in sections:
            section = self.slist(section, "a domain section such as (:predicates ...)")
            key = section.head()
            if key == ":requirements":
                self.requirements(section)
            elif key == ":types":
                self.types(section, info)
            elif key == ":constants":
                info.constants.update((c.text, t) for c, t in self.typed_names(section.items[1:], info.types))
            elif key == ":predicates":
                for predicate in section.items[1:]:
                    predicate = self.slist(predicate, "a predicate declaration (name ?x - type ...)")
                    pname = self.atom(predicate.items[0], "a predicate name") if predicate.items else None
                    if pname is None:
                        raise self.fail(predicate, "empty predicate declaration")
                    params = list(self.typed_names(predicate.items[1:], info.types))
                    self.variables([p for p, _ in params])
                    info.predicates[pname] = [t for _, t in params]
            elif key == ":action":
                self.action(section, info)
            else:
                raise self.fail(section, f"unknown domain section {key!r}")
        return info

    def types(self, section: SList, info: DomainInfo) -> None:
        """``a b - parent ...``: names (not variables, not the root type), declared parents, no cycle (pyperplan
        would loop)."""
        declared = list(self.typed_names(section.items[1:], None))
        for type_name, parent in declared:
            if type_name.text.startswith("?"):
                raise self.fail(type_name, f"type {type_name.text!r} must be a name, not a variable")
            if type_name.text == ROOT_TYPE:
                raise self.fail(type_name, f"{ROOT_TYPE!r} is the built-in root type: leave it out of (:types ...)")
            info.types[type_name.text] = parent
        for type_name, parent in reversed(declared):  # a type declared twice: its last parent counts
            if parent != ROOT_TYPE and parent not in info.types:
                raise self.fail(type_name, f"type {type_name.text!r} has an undeclared parent type {parent!r}")
            chain = [type_name.text]
            while chain[-1] != ROOT_TYPE:
                chain.append(info.types.get(chain[-1], ROOT_TYPE))
                if chain[-1] in chain[:-1]:
                    raise self.fail(type_name, f"the types form a cycle: {' - '.join(chain)}")

    def variables(self, names: list[Atom]) -> None:
        for name in names:
            if not name.text.startswith("?"):
                raise self.fail(name, f"parameter {name.text!r} must be a variable starting with '?'")

    def action(self, section: SList, info: DomainInfo) -> None:
        if len(section.items) < 2:
            raise self.fail(section, "action without a name")
        action = self.atom(section.items[1], "the action name")
        fields = section.items[2:]
        if len(fields) % 2:
            raise self.fail(section, f"action {action!r}: expected :keyword value pairs")
        parameters: dict[str, str] = {}
        for key_item, value in zip(fields[::2], fields[1::2]):
            key = self.atom(key_item, "an action keyword")
            if key == ":parameters":
                params = list(self.typed_names(self.slist(value, "a parameter list").items, info.types))
                self.variables([p for p, _ in params])
                parameters = {p.text: t for p, t in params}
            elif key == ":precondition":
                for atom in self.conjunction(value, allow_negation=False):
                    self.action_atom(atom, action, parameters, info)
            elif key == ":effect":
                for atom in self.conjunction(value, allow_negation=True):
                    self.action_atom(atom, action, parameters, info)
            else:
                raise self.fail(key_item, f"action {action!r}: unknown keyword {key!r}")

    def action_atom(self, atom: SList, action: str, parameters: dict[str, str], info: DomainInfo) -> None:
        pname = self.atom(atom.items[0], "a predicate name")
        if pname not in info.predicates:
            raise self.fail(atom, f"action {action!r} uses undeclared predicate {pname!r}")
        args = [self.atom(a, "an argument") for a in atom.items[1:]]
        if len(args) != len(info.predicates[pname]):
            raise self.fail(atom, f"predicate {pname!r} takes {len(info.predicates[pname])} arguments, got {len(args)}")
        for arg, item in zip(args, atom.items[1:]):
            if arg.startswith("?") and arg not in parameters:
                raise self.fail(item, f"action {action!r}: unknown variable {arg!r}")
            if not arg.startswith("?") and arg not in info.constants:
                raise self.fail(item, f"action {action!r}: unknown constant {arg!r}")


class _ProblemChecker(_Checker):
    def check(self, root: SList, info: DomainInfo) -> None:
        _, sections = self.header(root, "problem")
        objects = dict(info.constants)
        seen_goal = False
        for section in sections:
            section = self.slist(section, "a problem section such as (:init ...)")
            key = section.head()
            if key == ":domain":
                name = self.atom(section.items[1], "the domain name") if len(section.items) == 2 else None
                if name != info.name:
                    raise self.fail(section, f"problem is for domain {name!r}, not {info.name!r}")
            elif key == ":requirements":
                self.requirements(section)
            elif key == ":objects":
                for obj, type_ in self.typed_names(section.items[1:], info.types):
                    if objects.get(obj.text, type_) != type_:
                        raise self.fail(obj, f"object {obj.text!r} is already a {objects[obj.text]}")
                    objects[obj.text] = type_
            elif key == ":init":
                for fact in section.items[1:]:
                    self.ground_atom(self.slist(fact, "an initial fact"), objects, info)
            elif key == ":goal":
                if len(section.items) != 2:
                    raise self.fail(section, "(:goal ...) takes one formula")
                seen_goal = True
                for atom in self.conjunction(section.items[1], allow_negation=False):
                    self.ground_atom(atom, objects, info)
            else:
                raise self.fail(section, f"unknown problem section {key!r}")
        if not seen_goal:
            raise self.fail(root, "problem has no (:goal ...)")

    def ground_atom(self, atom: SList, objects: dict[str, str], info: DomainInfo) -> None:
        if not atom.items:
            raise self.fail(atom, "empty fact ()")
        pname = self.atom(atom.items[0], "a predicate name")
        if pname in UNSUPPORTED_HEADS or pname == "and":
            raise self.fail(atom, f"{pname!r} is not allowed here: list plain facts")
        if pname not in info.predicates:
            raise self.fail(atom, f"unknown predicate {pname!r}")
        expected = info.predicates[pname]
        args = atom.items[1:]
        if len(args) != len(expected):
            raise self.fail(atom, f"predicate {pname!r} takes {len(expected)} arguments, got {len(args)}")
        for position, (item, type_) in enumerate(zip(args, expected), start=1):
            name = self.atom(item, "an object name")
            if name not in objects:
                raise self.fail(item, f"unknown object {name!r} (not in :objects or the domain's constants)")
            if not info.is_subtype(objects[name], type_):
                raise self.fail(
                    item, f"argument {position} of {pname!r}: {name!r} is a {objects[name]}, expected a {type_}"
                )


# --------------------------------------------------------------------------------------------
# Grounded task
# --------------------------------------------------------------------------------------------
class GroundedTask(Task):
    """A pyperplan :class:`~pyperplan.task.Task` that also knows its objects' types.

    ``object_types``: every object and constant -> its declared type; ``type_parents``: the domain's
    type hierarchy; ``source``: where it was read from (for messages).
    """

    def __init__(self, task: Task, object_types: dict[str, str], type_parents: dict[str, str], source: str):
        super().__init__(task.name, task.facts, frozenset(task.initial_state), frozenset(task.goals), task.operators)
        self.object_types = object_types
        self.type_parents = type_parents
        self.source = source

    def is_a(self, obj: str, type_: str) -> bool:
        return obj in self.object_types and is_subtype(self.type_parents, self.object_types[obj], type_)

    @property
    def boxes(self) -> frozenset[str]:
        """Objects of type ``box`` or one of its subtypes."""
        return frozenset(obj for obj in self.object_types if self.is_a(obj, "box"))


def relaxed_reachable(task: Task) -> set[str]:
    """Facts reachable from the initial state when delete effects are ignored: an over-approximation
    of what any plan can achieve, so goals outside it are achieved by no operator sequence. Counts each
    operator's unmet preconditions, so the cost is linear in the task's size."""
    unmet = [len(op.preconditions) for op in task.operators]
    waiting: dict[str, list[int]] = {}
    for index, op in enumerate(task.operators):
        for fact in op.preconditions:
            waiting.setdefault(fact, []).append(index)
    reached: set[str] = set()
    frontier = list(task.initial_state)
    frontier += [fact for index, op in enumerate(task.operators) if not unmet[index] for fact in op.add_effects]
    while frontier:
        fact = frontier.pop()
        if fact in reached:
            continue
        reached.add(fact)
        for index in waiting.get(fact, ()):
            unmet[index] -= 1
            if unmet[index] == 0:
                frontier.extend(task.operators[index].add_effects)
    return reached


def _read(value: str | Path, kind: str) -> tuple[str, str]:
    """(text, source name) of a PDDL argument that is either a file path or PDDL text."""
    if isinstance(value, str) and "(" in value:
        return value, f"<{kind} text>"
    path = Path(value)
    if not is_file(path):
        raise PDDLError(str(path), None, f"no such {kind} file")
    return path.read_text(encoding="utf-8"), str(path)


def load_task(domain: str | Path, problem: str | Path) -> GroundedTask:
    """Parse and ground a PDDL domain and problem (each a file path or PDDL text) with pyperplan.

    Raises PDDLError for malformed or inconsistent input and UnreachableGoalError for goal facts no
    operator adds.
    """
    domain_text, domain_source = _read(domain, "domain")
    problem_text, problem_source = _read(problem, "problem")
    info = _DomainChecker(domain_source).check(read_sexpr(domain_text, domain_source))
    _ProblemChecker(problem_source).check(read_sexpr(problem_text, problem_source), info)

    parser = Parser(domain_source, problem_source)
    parser.domInput, parser.probInput = domain_text, problem_text
    try:
        parsed_domain = parser.parse_domain(read_from_file=False)
        parsed_problem = parser.parse_problem(parsed_domain, read_from_file=False)
    except (ParseError, SemanticError, ValueError) as error:  # what our check above does not catch
        raise PDDLError(f"{domain_source} + {problem_source}", None, f"pyperplan: {error}") from error
    object_types = {name: type_.name for name, type_ in parsed_problem.objects.items()}
    object_types.update({name: type_.name for name, type_ in parsed_domain.constants.items()})
    grounded = ground(parsed_problem)

    missing = sorted(grounded.goals - relaxed_reachable(grounded))
    if missing:
        raise UnreachableGoalError(problem_source, missing)
    return GroundedTask(grounded, object_types, dict(info.types), problem_source)
