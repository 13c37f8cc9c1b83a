"""PyBullet, imported without its build banner.

`import pybullet` prints "pybullet build time: …" from C to file descriptor 2. That breaks the
one-line CLI errors (a user mistake must be exactly one line on stderr), and
`contextlib.redirect_stderr` cannot catch a C write (pybullet-notes §2). So the import runs with
fd 2 on /dev/null, C's buffers flushed there before fd 2 is restored.
"""

from __future__ import annotations

import ctypes
import os
import sys
from types import ModuleType


def _import_quietly() -> ModuleType:
    sys.stderr.flush()
    libc = ctypes.CDLL(None)
    libc.fflush(None)
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        import pybullet

        libc.fflush(None)
        return pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


pybullet = _import_quietly()

__all__ = ["pybullet"]
