"""Checked reading of one YAML mapping: every key taken once, every value typed and bounded.

`ConfigError(field, message)` names the dotted path (`robots[1].wheels.diameter`), quotes the
value and says what is allowed, so the CLI prints one line and exits 2.
"""

from __future__ import annotations

import math
from typing import Any

from dcl_hil.errors import ConfigError


class Node:
    """One mapping of the YAML tree with its dotted path; every key must be taken exactly once."""

    def __init__(self, data: Any, path: str) -> None:
        if not isinstance(data, dict):
            raise ConfigError(path or "<file>", f"expected a mapping, got {show(data)}")
        self.data, self.path, self._taken = data, path, set()

    def at(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def raw(self, key: str, default: Any = ...) -> Any:
        self._taken.add(key)
        if key in self.data:
            return self.data[key]
        if default is ...:
            raise ConfigError(self.at(key), "is required")
        return default

    def num(
        self,
        key: str,
        default: Any = ...,
        *,
        lo: float | None = None,
        hi: float | None = None,
        lo_open: bool = False,
    ) -> float:
        return number(self.raw(key, default), self.at(key), lo=lo, hi=hi, lo_open=lo_open)

    def integer(
        self, key: str, default: Any = ..., *, lo: int | None = None, hi: int | None = None
    ) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(self.at(key), f"{show(value)} is not an integer")
        if lo is not None and value < lo:
            raise ConfigError(self.at(key), f"{short(value)} is below the minimum {lo}")
        if hi is not None and value > hi:
            raise ConfigError(self.at(key), f"{short(value)} is above the maximum {hi}")
        return value

    def text(self, key: str, default: Any = ..., *, choices: tuple[str, ...] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise ConfigError(self.at(key), f"{show(value)} is not a string")
        if choices is not None and value not in choices:
            raise ConfigError(self.at(key), f"{value!r} is not one of {', '.join(choices)}")
        return value

    def child(self, key: str, default: Any = ...) -> Node:
        return Node(self.raw(key, default), self.at(key))

    def items(self, key: str, default: Any = ..., *, most: int) -> list[tuple[str, Any]]:
        """(field, value) of each entry of a list of at most `most` entries."""
        value = self.raw(key, default)
        if not isinstance(value, list):
            raise ConfigError(self.at(key), f"expected a list, got {show(value)}")
        if len(value) > most:
            raise ConfigError(self.at(key), f"has {len(value)} entries; at most {most} allowed")
        return [(f"{self.at(key)}[{i}]", v) for i, v in enumerate(value)]

    def done(self) -> None:
        unknown = sorted(set(map(str, self.data)) - self._taken)
        if unknown:
            allowed = ", ".join(sorted(self._taken))
            raise ConfigError(self.at(unknown[0]), f"unknown key; allowed here: {allowed}")


def short(value: Any) -> str:
    """`repr(value)`, cut to one readable line (a 400-digit number is still a mistake)."""
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def show(value: Any) -> str:
    return f"{short(value)} ({type(value).__name__})"


def number(
    value: Any,
    field: str,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(field, f"{show(value)} is not a number")
    try:
        x = float(value)
    except OverflowError:
        raise ConfigError(field, f"{show(value)} is too large") from None
    if not math.isfinite(x):
        raise ConfigError(field, f"{value!r} is not finite")
    if lo is not None and (x <= lo if lo_open else x < lo):
        raise ConfigError(field, f"{value!r} must be {'>' if lo_open else '>='} {lo:g}")
    if hi is not None and x > hi:
        raise ConfigError(field, f"{value!r} must be <= {hi:g}")
    return x


def triple(value: Any, field: str, names: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(field, f"{show(value)} must be a list [{names}]")
    a, b, c = (number(v, f"{field}[{i}]") for i, v in enumerate(value))
    return a, b, c
