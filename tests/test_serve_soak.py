"""Soak: `dcl-hil serve lidar` and `serve encoders --md49` outlive thousands of abusive
connections of every kind (probes, busy-port retries, Telnet garbage, random bytes, malformed
subnegotiations, half requests, mid-scan disconnects, clients that never read), while
well-behaved clients of both endpoints of both servers are answered correctly between them."""

from __future__ import annotations

import pytest
from serve_abuse import soak

pytestmark = [pytest.mark.realtime, pytest.mark.soak]
RFC = ("probe", "reset_probe", "malformed", "bad_baud", "random", "half", "mid_scan")
RFC += ("never_reads", "busy_retry")


def test_soak_servers_outlive_abuse(tmp_path):
    result = soak(tmp_path, duration=24.0, batch_s=3.0)
    assert result.deaths == [] and result.exit_codes == {"lidar": 0, "md49": 0}
    assert result.failures == []
    assert result.good >= 8  # at least one round after the warm-up, every endpoint
    assert result.abusive_total >= 600
    for name, grown in result.rss_growth.items():
        assert grown <= 5 * 2**20, f"{name} RSS grew {grown / 2**20:.1f} MB"
    goods_per_endpoint = result.good // 4
    for name, stats in result.stats.items():
        # every connection was accepted and ended; the well-behaved RFC clients among them
        assert stats["rfc2217_clients"] >= result.of(name, *RFC) + goods_per_endpoint
        assert stats["telnet_malformed"] >= result.of(name, "malformed")
        assert stats["settings_rejected"] >= result.of(name, "bad_baud")
        assert stats["rfc2217_clients_lost"] >= result.of(name, "reset_probe")
        assert stats["lines_released"] >= goods_per_endpoint  # pyserial opens with DTR on
