"""Work measured as Python line events, so complexity tests need no timing."""

from __future__ import annotations

import sys
from collections.abc import Callable
from types import ModuleType


def python_lines(module: ModuleType, fn: Callable[..., object], *args: object) -> int:
    """Python line events executed inside `module`'s source file while `fn(*args)` runs."""
    count = 0
    filename = module.__file__

    def tracer(frame, event, arg):
        nonlocal count
        if frame.f_code.co_filename == filename:
            if event == "line":
                count += 1
            return tracer
        return None

    sys.settrace(tracer)
    try:
        fn(*args)
    finally:
        sys.settrace(None)
    return count
