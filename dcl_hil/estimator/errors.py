"""Errors of the estimator package.

DclHilError
└── EstimatorError            misuse of an estimator or a malformed inter-robot message
    ├── UnknownMethodError    a method name not in the registry (also a ConfigError: exit 2)
    └── MessageFormatError    bytes that are not a valid message (wrong length/version/type)
"""

from __future__ import annotations

from dcl_hil.errors import ConfigError, DclHilError


class EstimatorError(DclHilError):
    """Base of the estimator's deliberate errors."""


class UnknownMethodError(EstimatorError, ConfigError):
    def __init__(self, name: str, valid: list[str]) -> None:
        ConfigError.__init__(self, "method", f"unknown method {name!r}; choose from {valid}")


class MessageFormatError(EstimatorError, ValueError):
    """Raised by `from_bytes` on a wrong length, version or type byte."""
