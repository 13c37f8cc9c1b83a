"""The A2M8 mock under a request flood: linear work per chunk, bounded request history."""

from __future__ import annotations

from rplidar_support import ROOM
from work_count import python_lines

from firmware_mocks import rplidar_a2
from firmware_mocks.rplidar_a2 import REQUESTS_KEPT, RplidarA2

GET_INFO = bytes([0xA5, 0x50])
GET_HEALTH = bytes([0xA5, 0x52])


def _flood_lines(requests: int) -> int:
    dev = RplidarA2(ROOM)
    lines = python_lines(rplidar_a2, dev.receive, GET_INFO * requests, 1.0)
    assert len(dev.transmit(2.0)) == requests  # every request answered
    return lines


def test_a_chunk_of_requests_costs_work_linear_in_its_length():
    small, large = _flood_lines(256), _flood_lines(1024)
    # rebuilding the reply queue per request made this ~N²/2 lines (~130 000 at 512)
    assert large < 40 * 1024
    assert large < 5 * small


def test_request_history_keeps_only_the_latest():
    dev = RplidarA2(ROOM)
    dev.receive(GET_HEALTH * (REQUESTS_KEPT + 500), 1.0)
    dev.receive(GET_INFO, 1.1)
    assert len(dev.requests_seen) == REQUESTS_KEPT
    assert dev.requests_seen[-1].cmd == 0x50
    assert all(r.cmd == 0x52 for r in list(dev.requests_seen)[:-1])
