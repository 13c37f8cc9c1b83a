"""The fault log: one JSON line per fault start and end, so a test can line up what a client saw
with what the device did (`{"t": 5.0, "device": "lidar", "robot": null, "kind": "stall",
"phase": "start", ...params}`; `t` in seconds from the start of the schedule)."""

from __future__ import annotations

import json
import pathlib
import threading
from typing import Any

from firmware_mocks.faults.schedule import Fault


class FaultLog:
    """Events in memory (`events`) and, with a `path`, appended to a JSONL file as they happen.

    One log may be shared by every device of an emulated bench (and by threads: `record` locks).
    """

    def __init__(self, path: str | pathlib.Path | None = None) -> None:
        self.events: list[dict[str, Any]] = []
        self._lock = threading.Lock()
        self._file = None if path is None else open(path, "w", encoding="utf-8")  # noqa: SIM115

    def record(self, t: float, fault: Fault, phase: str) -> dict[str, Any]:
        event = {"t": round(t, 6), "phase": phase, **fault.log_fields()}
        with self._lock:
            self.events.append(event)
            if self._file is not None:
                self._file.write(json.dumps(event) + "\n")
                self._file.flush()
        return event

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
