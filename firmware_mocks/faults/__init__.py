"""Fault schedules for the firmware mocks: data, not code paths sprinkled through the mocks.

    schedule = load_schedule("faults.yaml")                 # or parse_schedule(plain data)
    lidar = FaultySerial(RplidarA2(room), "lidar", schedule, seed=1, log=FaultLog("log.jsonl"))
    lidar.inject("stall", t=3.0, duration=1.5)              # the same faults from Python

`kinds.KINDS` lists every kind, its devices and parameters; `serial.FaultySerial` applies them
between a serial mock and its transport, `can.FaultyCanNode` between the CAN node and its bus;
`timeline.FaultTimeline` orders them in time.
"""

from firmware_mocks.faults.can import FaultyCanNode
from firmware_mocks.faults.kinds import KINDS, kinds_of
from firmware_mocks.faults.log import FaultLog
from firmware_mocks.faults.schedule import Fault, load_schedule, make_fault, parse_schedule
from firmware_mocks.faults.serial import FaultySerial
from firmware_mocks.faults.timeline import ActiveFault, FaultHooks, FaultTimeline

__all__ = [
    "KINDS",
    "ActiveFault",
    "Fault",
    "FaultHooks",
    "FaultLog",
    "FaultTimeline",
    "FaultyCanNode",
    "FaultySerial",
    "kinds_of",
    "load_schedule",
    "make_fault",
    "parse_schedule",
]
