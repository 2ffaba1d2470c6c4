"""One typed loader for every settings dataclass of the package (planner, query, search, optimisers,
simulator, contact models, records, sweeps).

A settings class is a frozen dataclass; its annotations say what each key holds and `setting` adds a
range check from the field's metadata::

    @dataclasses.dataclass(frozen=True)
    class LiftConfig:
        height: float = setting("positive")
        duration: float = setting("positive", default=0.5)

    LiftConfig_ = load(LiftConfig, "lift.yaml")          # a YAML file, or a mapping: load(LiftConfig, {...})
    to_mapping(LiftConfig_)                               # plain YAML/JSON values; load() reads them back

Annotations understood: ``bool``, ``int``, ``float`` (finite; ints accepted), ``str``, ``pathlib.Path``,
``Literal[...]`` (one of the choices), ``tuple[T, ...]`` (a list), ``tuple[T1, T2]`` (a list of that
length), ``Mapping[str, T]`` / ``dict[str, T]``, ``Any`` (taken as is), nested settings dataclasses,
and unions (``X | None``; others tried in order). Unknown keys, missing required keys, wrong types and
failed checks raise `sydebo.errors.ConfigError` naming the file, the YAML line, the key path, what was
expected and what was found. Cross-field rules stay in the class's ``__post_init__`` (raise
`ConfigError` there; the loader adds the location).
"""

from __future__ import annotations

import collections.abc
import dataclasses
import math
import numbers
import re
import types
import typing
from pathlib import Path
from typing import Any, Callable, Mapping

import yaml

from .errors import UNSET, ConfigError

T = typing.TypeVar("T")


# ------------------------------------------------------------------------------------------------
# range checks by name (field metadata "check")
# ------------------------------------------------------------------------------------------------
def _interval(value) -> bool:
    return len(value) == 2 and 0 <= value[0] < value[1]


def _finite(values) -> bool:
    return all(math.isfinite(x) for x in values)


# A name that may stand in a PDDL task: lower case, since PDDL names are case-insensitive.
IDENTIFIER = re.compile(r"[a-z][a-z0-9_-]*")
# Integers are 64-bit (torch's and numpy's).
INT_LIMIT = 2**63


CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "positive": (lambda v: v > 0, "> 0"),
    "non_negative": (lambda v: v >= 0, ">= 0"),
    "at_least_one": (lambda v: v >= 1, ">= 1"),
    "fraction": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "angle": (lambda v: -math.pi / 2 <= v <= math.pi / 2, "in [-pi/2, pi/2]"),
    "durations": (lambda v: len(v) > 0 and all(x > 0 for x in v), "a non-empty list of positive durations"),
    "positive_entries": (lambda v: len(v) > 0 and _finite(v) and all(x > 0 for x in v),
                         "a non-empty list of finite positive numbers"),
    "finite_entries": (_finite, "finite numbers"),
    "finite": (math.isfinite, "a finite number"),
    "interval": (_interval, "[low, high] with 0 <= low < high"),
    "not_empty": (lambda v: len(v) > 0, "a non-empty value"),
    "non_negative_values": (lambda v: all(math.isfinite(x) and x >= 0 for x in v.values()), "costs >= 0"),
    "identifier": (lambda v: IDENTIFIER.fullmatch(v) is not None,
                   "a lower-case name of letters, digits, '_' and '-' that starts with a letter"),
    "seed": (lambda v: 0 <= v < INT_LIMIT, "in [0, 2**63)"),  # numpy's and torch's generators
}


def setting(check: str | None = None, **kwargs):
    """A dataclass field whose value must pass the named check of `CHECKS` (None values skip it)."""
    if check is not None and check not in CHECKS:
        raise KeyError(f"unknown check {check!r}; known: {sorted(CHECKS)}")
    metadata = dict(kwargs.pop("metadata", {}), **({"check": check} if check else {}))
    return dataclasses.field(metadata=metadata, **kwargs)


def validate(settings: Any, error: type[ConfigError] = ConfigError) -> None:
    """Run the field checks and the ``Literal`` choices of a settings instance (for ``__post_init__``, so
    that settings built in code are checked like loaded ones; the loader also checks, with the YAML line)."""
    hints = typing.get_type_hints(type(settings))
    for field in dataclasses.fields(settings):
        check, value = field.metadata.get("check"), getattr(settings, field.name)
        choices = _choices(hints[field.name])
        if choices is not None and value not in choices:
            raise error(key=field.name, expected=f"one of {list(choices)}", got=value)
        if check is None or value is None:
            continue
        if not _passes(check, value):
            raise error(key=field.name, expected=CHECKS[check][1], got=value)


def _choices(hint) -> tuple | None:
    """The values a ``Literal[...]`` (or ``Literal[...] | None``) annotation allows, else None."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        literals = [_choices(arg) for arg in typing.get_args(hint) if arg is not type(None)]
        return literals[0] + (None,) if len(literals) == 1 and literals[0] is not None else None
    return typing.get_args(hint) if typing.get_origin(hint) is typing.Literal else None


def _passes(check: str, value: Any) -> bool:
    try:
        return bool(CHECKS[check][0](value))
    except (TypeError, OverflowError):  # a value of the wrong kind, built in code, or an int beyond float
        return False


# ------------------------------------------------------------------------------------------------
# YAML with line numbers
# ------------------------------------------------------------------------------------------------
class LinedDict(dict):
    """A YAML mapping that remembers the line (1-based) of each key: ``lines[key]``."""

    lines: dict[str, int]


class _LineLoader(yaml.SafeLoader):
    def construct_mapping(self, node, deep=False):
        mapping = LinedDict(super().construct_mapping(node, deep=deep))
        mapping.lines = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if key in mapping.lines:  # YAML would keep the last value silently
                raise yaml.constructor.ConstructorError(
                    None, None, f"duplicate key {key!r} (first at line {mapping.lines[key]})", key_node.start_mark)
            mapping.lines[key] = key_node.start_mark.line + 1
        return mapping


_LineLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _LineLoader.construct_mapping)


def read_yaml(path: str | Path, error: type[ConfigError] = ConfigError) -> Any:
    """The YAML document of ``path`` with its mappings as `LinedDict`; a missing file or a YAML syntax error
    raises ``error`` naming the file and the line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error("file not found", source=str(path)) from None
    except IsADirectoryError:
        raise error("is a folder, not a YAML file", source=str(path)) from None
    except (OSError, ValueError) as problem:  # unreadable, not UTF-8, a NUL in the name
        raise error(f"cannot be read ({getattr(problem, 'strerror', None) or problem})", source=str(path)) from None
    try:
        return yaml.load(text, Loader=_LineLoader)
    except yaml.YAMLError as problem:
        mark = getattr(problem, "problem_mark", None)
        reason = getattr(problem, "problem", None) or str(problem)
        raise error(f"not valid YAML: {reason}", source=str(path), line=mark.line + 1 if mark else None) from None


def _line(data: Any, key: str) -> int | None:
    return getattr(data, "lines", {}).get(key)


def _first_line(data: Any) -> int | None:
    """The line a YAML mapping starts on (its first key's), None for other values."""
    lines = getattr(data, "lines", None)
    return min(lines.values()) if lines else None


_KEY_PART = re.compile(r"([^.\[\]]+)|\[(\d+)\]")


def line_of(data: Any, key: str | None) -> int | None:
    """The YAML line of the deepest part of the dotted key path ``key`` (``boxes[3].size``) found in ``data``
    (a document read by `read_yaml`), None where the YAML gives none."""
    line = _first_line(data)
    for name, index in _KEY_PART.findall(key or ""):
        if index:
            if not isinstance(data, (list, tuple)) or int(index) >= len(data):
                break
            data = data[int(index)]
            line = _first_line(data) or line
        else:
            if not isinstance(data, Mapping) or name not in data:
                break
            line = _line(data, name) or line
            data = data[name]
    return line


# ------------------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------------------
def load(cls: type[T], data: Any, source: str | None = None, error: type[ConfigError] = ConfigError) -> T:
    """An instance of the settings dataclass ``cls`` from a mapping, or from a YAML file when ``data`` is a
    path (`read_yaml`); None or an empty document gives the defaults. ``error``: the `ConfigError`
    subclass to raise."""
    if isinstance(data, (str, Path)):
        source = source or str(data)
        data = read_yaml(data, error)
    return build(cls, data, source, error)


def build(cls: type[T], data: Any, source: str | None = None, error: type[ConfigError] = ConfigError) -> T:
    """An instance of ``cls`` from a YAML document already read (a mapping; None gives the defaults; any
    other value is refused, a string too: it is never taken for a path)."""
    return _build(cls, {} if data is None else data, _Context(source, error), "")


@dataclasses.dataclass(frozen=True)
class _Context:
    source: str | None
    error: type[ConfigError]

    def fail(self, key: str, line: int | None, expected: str | None = None, got: Any = UNSET, message: str | None = None):
        return self.error(message, source=self.source, line=line, key=key or None, expected=expected, got=got)


def _build(cls, data: Any, ctx: _Context, path: str, line: int | None = None, base: Any = None):
    """``cls`` from the mapping ``data``; a key it leaves out keeps ``base``'s value (an instance of
    ``cls``), else the field's default. A nested section given in part overrides only its keys: the rest
    keep the field's own default instance (``admm.ddp`` keeps ADMM's one-step DDP, not `DDPOptions()`)."""
    line = line or _first_line(data)
    if not isinstance(data, Mapping):
        raise ctx.fail(path, line, f"a mapping of {cls.__name__} settings", data)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(str(k) for k in set(data) - set(fields))
    if unknown:
        key = f"{path}.{unknown[0]}" if path else unknown[0]
        raise ctx.fail(key, _line(data, unknown[0]) or line,
                       message=f"unknown key{'s' if len(unknown) > 1 else ''} {unknown}; known: {sorted(fields)}")
    values = {}
    for name, field in fields.items():
        key = f"{path}.{name}" if path else name
        inherited = getattr(base, name) if base is not None else field.default
        if name not in data:
            if base is not None:
                values[name] = inherited
            elif field.default is dataclasses.MISSING and field.default_factory is dataclasses.MISSING:
                raise ctx.fail(key, line, message="missing (required)")
            continue
        if dataclasses.is_dataclass(hints[name]) and dataclasses.is_dataclass(inherited) \
                and isinstance(data[name], Mapping):
            values[name] = _build(hints[name], data[name], ctx, key, _line(data, name) or line, base=inherited)
            continue
        values[name] = _checked(hints[name], field.metadata.get("check"), data[name], ctx, key, _line(data, name) or line)
    try:
        return cls(**values)
    except ConfigError as problem:  # a rule of the class: the line of the key it names
        raise problem.located(ctx.source, line_of(data, problem.key) or line, path or None) from None
    except (TypeError, ValueError) as problem:
        raise ctx.fail(path, line, message=str(problem)) from None


def _checked(hint, check: str | None, value: Any, ctx: _Context, key: str, line: int | None):
    """``value`` converted to ``hint`` and passing the named check."""
    converted = _convert(hint, value, ctx, key, line)
    if check is not None and converted is not None and not _passes(check, converted):
        raise ctx.fail(key, line, CHECKS[check][1], value)
    return converted


def check_value(key: str, value: Any, hint: Any = Any, check: str | None = None,
                error: type[ConfigError] = ConfigError) -> Any:
    """``value`` checked as a setting annotated ``hint`` with the named check of `CHECKS` (for function
    arguments and command-line options): the converted value, or ``error`` naming ``key``."""
    return _checked(hint, check, value, _Context(None, error), key, None)


def _convert(hint, value: Any, ctx: _Context, key: str, line: int | None):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [arg for arg in args if arg is not type(None)]
        for option in options[:-1]:
            try:
                return _convert(option, value, ctx, key, line)
            except ConfigError:
                continue
        return _convert(options[-1], value, ctx, key, line)
    if dataclasses.is_dataclass(hint):
        return _build(hint, value, ctx, key, line)
    if origin is typing.Literal:
        if value not in args or isinstance(value, bool) != any(isinstance(a, bool) for a in args):
            raise ctx.fail(key, line, f"one of {list(args)}", value)
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ctx.fail(key, line, "a list", value)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(args[0], item, ctx, f"{key}[{i}]", _first_line(item) or line)
                         for i, item in enumerate(value))
        if len(value) != len(args):
            raise ctx.fail(key, line, f"a list of {len(args)} values", value)
        return tuple(_convert(arg, item, ctx, f"{key}[{i}]", line) for i, (arg, item) in enumerate(zip(args, value)))
    if origin in (dict, collections.abc.Mapping) or hint in (dict, Mapping):
        if not isinstance(value, Mapping):
            raise ctx.fail(key, line, "a mapping", value)
        item = args[1] if len(args) == 2 else Any
        return {str(k): _convert(item, v, ctx, f"{key}.{k}", _line(value, k) or line) for k, v in value.items()}
    return _scalar(hint, value, ctx, key, line)


def _scalar(hint, value: Any, ctx: _Context, key: str, line: int | None):
    if hint is bool:
        if not isinstance(value, bool):
            raise ctx.fail(key, line, "true or false", value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ctx.fail(key, line, "an integer", value)
        if not -INT_LIMIT <= value < INT_LIMIT:
            raise ctx.fail(key, line, "an integer in [-2**63, 2**63)", value)
        return int(value)
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not _passes("finite", value):
            raise ctx.fail(key, line, "a finite number", value)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ctx.fail(key, line, "a string", value)
        return value
    if hint is Path:
        if not isinstance(value, (str, Path)) or not str(value):
            raise ctx.fail(key, line, "a path", value)
        return Path(value)
    raise TypeError(f"{key}: the loader does not know the type {hint!r}")


# ------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------
def to_mapping(settings: Any) -> Any:
    """A settings dataclass (recursively) as plain YAML/JSON values: mappings, lists, scalars, paths as
    strings; `load` reads the result back to an equal instance."""
    if dataclasses.is_dataclass(settings) and not isinstance(settings, type):
        return {f.name: to_mapping(getattr(settings, f.name)) for f in dataclasses.fields(settings) if f.init}
    if isinstance(settings, Mapping):
        return {k: to_mapping(v) for k, v in settings.items()}
    if isinstance(settings, (list, tuple)):
        return [to_mapping(v) for v in settings]
    if isinstance(settings, Path):
        return str(settings)
    return settings
