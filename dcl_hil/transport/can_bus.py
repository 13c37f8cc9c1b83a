"""A python-can bus in simulated time, for lockstep runs: no threads, no wall clock (the CAN
counterpart of the timed serial wire in `wire.py`).

`SimCanNetwork(clock)` is one CAN segment; `network.bus()` makes a `BusABC` on it. A frame sent at
simulated time t (its `timestamp`, or `clock()` when it has none) reaches the other buses at
t + `frame_time` (an 8-byte frame at 500 kbit/s ≈ 0.25 ms; behind the previous frame if the
wire is still busy) and is delivered by `recv` only once
`clock()` has reached that time; `recv` never blocks or sleeps, whatever its timeout, so an
unmodified driver (`CanWheelEncoder.poll`) runs in a single-threaded simulation.
"""

from __future__ import annotations

import heapq
import itertools
from collections.abc import Callable

import can

FRAME_TIME_500K = 125 / 500_000  # 8-byte standard frame with typical stuffing [s]


class SimCanNetwork:
    """One simulated CAN segment shared by several `SimCanBus` objects."""

    def __init__(self, clock: Callable[[], float], frame_time: float = FRAME_TIME_500K) -> None:
        self.clock = clock
        self.frame_time = frame_time
        self._buses: list[SimCanBus] = []
        self._bus_free = float("-inf")

    def bus(self, channel: str = "sim", **kwargs: object) -> SimCanBus:
        bus = SimCanBus(self, channel=channel, **kwargs)
        self._buses.append(bus)
        return bus

    def _broadcast(self, sender: SimCanBus, msg: can.Message) -> None:
        t = msg.timestamp if msg.timestamp else self.clock()
        arrival = max(t, self._bus_free) + self.frame_time  # frames serialize on the wire
        self._bus_free = arrival
        for bus in self._buses:
            if bus is not sender or bus.receive_own_messages:
                bus._enqueue(msg, arrival)

    def _detach(self, bus: SimCanBus) -> None:
        if bus in self._buses:
            self._buses.remove(bus)


class SimCanBus(can.BusABC):
    """`BusABC` over a `SimCanNetwork`; received copies carry their simulated arrival time."""

    def __init__(
        self,
        network: SimCanNetwork,
        channel: str = "sim",
        receive_own_messages: bool = False,
        **kwargs: object,
    ) -> None:
        self.network = network
        self.receive_own_messages = receive_own_messages
        self.channel_info = f"simulated CAN '{channel}'"
        self._queue: list[tuple[float, int, can.Message]] = []
        self._order = itertools.count()
        super().__init__(channel=channel, **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if self._is_shutdown:
            raise can.CanOperationError("Cannot operate on a closed bus")
        self.network._broadcast(self, msg)

    def _enqueue(self, msg: can.Message, arrival: float) -> None:
        copy = can.Message(
            timestamp=arrival,
            arbitration_id=msg.arbitration_id,
            is_extended_id=msg.is_extended_id,
            is_remote_frame=msg.is_remote_frame,
            is_error_frame=msg.is_error_frame,
            dlc=msg.dlc,
            data=bytes(msg.data),
            channel=self.channel_info,
            is_rx=True,
        )
        heapq.heappush(self._queue, (arrival, next(self._order), copy))

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._queue and self._queue[0][0] <= self.network.clock():
            return heapq.heappop(self._queue)[2], False
        return None, False

    def shutdown(self) -> None:
        self.network._detach(self)
        super().shutdown()
