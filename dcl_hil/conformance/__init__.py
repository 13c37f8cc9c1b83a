"""Conformance checks of any device against the protocol references (`dcl-hil conformance`).

`check_lidar(url)`, `check_md49(url)` and `check_can(spec)` run every check of one device and
return a `Report` (table, JSON, JUnit XML). Checks are sans-I/O probes (`probe`): what to send,
what the reply must be, which figures to keep; `links` carries them over a pyserial port, a
lockstep `WirePort` or a python-can bus. Check names are stable identifiers, listed with what
they check and the reference section in each module's `CHECKS` and in docs/testing.md.
"""

from dcl_hil.conformance.links import BusLink, PortLink
from dcl_hil.conformance.report import CheckResult, Report
from dcl_hil.conformance.run import check_can, check_lidar, check_md49

__all__ = [
    "BusLink",
    "CheckResult",
    "PortLink",
    "Report",
    "check_can",
    "check_lidar",
    "check_md49",
]
