"""Errors of the evaluation outputs."""

from __future__ import annotations

from dcl_hil.errors import DclHilError


class OutputExistsError(DclHilError, FileExistsError):
    """An output file or bag exists already: results are never overwritten."""
