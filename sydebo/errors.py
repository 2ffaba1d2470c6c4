"""The package's error family: every error raised for bad input or an impossible request derives from
`SydeboError` (and from `ValueError`, so existing ``except ValueError`` handlers keep working).

`ConfigError` is the configuration member: it names the file, the YAML line (when the file gives
one), the key path, what was expected and what was found. The other layers define their own members
(`sydebo.scenes.SceneError`, `sydebo.symbolic.SymbolicError`, `sydebo.query.QueryError`,
`sydebo.sim.SimError`, ...), so a caller can catch one layer's errors or all of them.
"""

from __future__ import annotations

from typing import Any

UNSET = object()  # "no value given" (None is a value)


class SydeboError(ValueError):
    """Base of the package's errors for bad input (a file, a configuration, a scene, a request)."""


class ConfigError(SydeboError):
    """A configuration value that is missing, unknown, of the wrong type or out of range.

    Built either from a finished ``message`` or from its parts: ``source`` (file or description),
    ``line`` (1-based, when known), ``key`` (dotted path, e.g. ``admm.max_iterations``), ``expected``
    (a phrase: "an integer >= 1") and ``got`` (the value found). The parts stay available as attributes.
    """

    def __init__(self, message: str | None = None, *, source: str | None = None, line: int | None = None,
                 key: str | None = None, expected: str | None = None, got: Any = UNSET):
        self.source, self.line, self.key, self.expected = source, line, key, expected
        self.got = None if got is UNSET else got
        if message is None:
            message = f"expected {expected}" if expected else "invalid value"
        if got is not UNSET:
            message += f", got {got!r}"
        self.detail = message
        super().__init__(self._render())

    def _render(self) -> str:
        where = [part for part in (self.source, f"line {self.line}" if self.line else None) if part]
        prefix = ", ".join(where)
        body = f"{self.key}: {self.detail}" if self.key else self.detail
        return f"{prefix}: {body}" if prefix else body

    def located(self, source: str | None = None, line: int | None = None, key_prefix: str | None = None) -> "ConfigError":
        """The same error with the location filled in where it was unknown (``key_prefix`` prepended)."""
        key = self.key
        if key_prefix:
            key = f"{key_prefix}.{key}" if key else key_prefix
        return type(self)(self.detail, source=self.source or source, line=self.line or line, key=key,
                          expected=self.expected)
