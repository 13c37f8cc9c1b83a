"""`FaultyCanNode`: a CAN node seen through its fault schedule, itself a node (`transmit(t)`).

It sits between `CanEncoderNode.transmit` and whatever carries the frames (a simulated segment,
a python-can bus, the SLCAN adapter), as `FaultySerial` does for serial mocks:

- `drop{rate}`: each frame lost with probability `rate` (one draw per frame in stream order);
  `rate: 1` for a `duration` is a burst of lost frames. Their seq numbers are used up, so the
  receiver sees the gap;
- `stall{fifo}`: the adapter hands nothing on; the first `fifo` frames wait and go when it ends
  (timestamped then), the rest are lost;
- `late{delay}`: every frame reaches the bus `delay` s after the node queued it (arbitration lost
  to a busy bus, a transmit queue stuck behind other traffic). What a receiver sees: the frame at
  queue time + `delay` — its `timestamp`, the time it is on the bus, says so — while its payload's
  `latch_age` is what the node measured, so a driver's latch estimate is `delay` late. Frames
  keep their order (a CAN transmit queue is FIFO): none overtakes a late one;
- every other kind goes to the node's `fault_started` / `fault_ended` hooks at its exact time
  (`bus_off`, `reboot`, `counter_reset`, `stuck`: see `can_encoder_node`).

Nothing is lost uncounted: node_frames − dropped − stall_lost = handed_on + `held`, and the
frames the node lost while bus-off are its `bus_off_frames` (all in `stats()`).
From Python: `inject(kind, t, duration=None, **params)` and `clear(t)`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import can

from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault
from firmware_mocks.faults.timeline import ActiveFault
from firmware_mocks.faults.wrapper import FaultWrapper

STAT_KEYS = (
    "node_frames",  # frames the node queued
    "dropped_frames",
    "stall_held_frames",  # held during a stall, sent when it ended
    "stall_lost_frames",  # beyond the FIFO: lost
    "late_frames",  # delayed by a `late`
    "handed_on_frames",  # what the bus got
    "bus_off_frames",  # never queued: the node was bus-off (the node's own counter)
)


class FaultyCanNode(FaultWrapper):
    """`node` with the `can` entries of `schedule` applied from node time `t0`."""

    STAT_KEYS = STAT_KEYS

    def __init__(
        self,
        node: Any,
        schedule: Sequence[Fault] = (),
        *,
        robot: str | None = None,
        seed: int = 0,
        t0: float = 0.0,
        log: FaultLog | None = None,
    ) -> None:
        super().__init__(node, "can", schedule, robot=robot, seed=seed, t0=t0, log=log)
        # on their way, in bus order: (node time from which it is handed on, frame)
        self._out: list[tuple[float, can.Message]] = []
        self._held: list[can.Message] = []  # in the adapter FIFO of a stall in progress
        self._fifo = 0
        self._fetched = 0.0  # the node time the frames being passed were asked for
        # (release, timestamp) of the last frame a fault held: none may overtake it
        self._line = (float("-inf"), float("-inf"))

    def transmit(self, t: float) -> list[can.Message]:
        """Frames on the bus by `t`, in order, timestamped with their time on the bus."""
        self._advance(t)
        self._collect(t)
        n = next((i for i, (due, _) in enumerate(self._out) if due > t), len(self._out))
        out, self._out = [msg for _, msg in self._out[:n]], self._out[n:]
        self.counters["handed_on_frames"] += len(out)
        return out

    def send_due(self, bus: can.BusABC, t: float) -> int:
        """Send every frame on the bus by `t` on `bus`; return how many."""
        frames = self.transmit(t)
        for msg in frames:
            bus.send(msg)
        return len(frames)

    @property
    def held(self) -> int:
        """Frames waiting: in a stalled adapter, or late."""
        return len(self._held) + len(self._out)

    # -- internals ----------------------------------------------------------------------------
    def _from_device(self, t: float) -> list[can.Message]:
        frames = self.device.transmit(t)
        self._fetched = t
        self.counters["node_frames"] += len(frames)
        return frames

    def _ready(self, item: can.Message) -> float:
        return item.timestamp

    def _pass(self, item: can.Message) -> None:
        for entry in self.timeline.active:
            if entry.fault.kind == "drop" and entry.draw.random() < entry.fault.params["rate"]:
                self.counters["dropped_frames"] += 1
                return
        if self.timeline.any("stall") is not None:
            if len(self._held) < self._fifo:
                self._held.append(item)
            else:
                self.counters["stall_lost_frames"] += 1
            return
        delays = [a.fault.params["delay"] for a in self.timeline.active if a.fault.kind == "late"]
        delay = float(max(delays, default=0.0))
        if delays:
            self.counters["late_frames"] += 1
        self._queue(item, self._fetched + delay, item.timestamp + delay, held=bool(delays))

    def _queue(self, msg: can.Message, due: float, timestamp: float, *, held: bool) -> None:
        """Hand `msg` on from node time `due`, on the bus at `timestamp`, never before a frame
        a fault `held` (CAN transmit queues are FIFO); frames no fault touched keep their times."""
        due, msg.timestamp = max(due, self._line[0]), max(timestamp, self._line[1])
        if held:
            self._line = (due, msg.timestamp)
        self._out.append((due, msg))

    def _start(self, t: float, entry: ActiveFault) -> None:
        if entry.fault.kind == "stall" and self.timeline.any("stall") is entry:
            self._fifo = int(entry.fault.params["fifo"])
        self._hook_started(t, entry)

    def _end(self, t: float, entry: ActiveFault) -> None:
        if entry.fault.kind == "stall" and self.timeline.any("stall") is None:
            self.counters["stall_held_frames"] += len(self._held)
            for msg in self._held:
                self._queue(msg, t, t, held=True)
            self._held.clear()
        self._hook_ended(t, entry)
