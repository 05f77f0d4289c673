"""Two gateways in two processes over python-can's udp_multicast interface, inside a private network
namespace that has only loopback (so nothing is ever sent on the host network)."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

PEER = Path(__file__).with_name("udp_peer.py")


def namespace_unavailable() -> str | None:
    """Why an isolated network namespace cannot be made here (None when it can)."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed"
    try:
        probe = subprocess.run(["unshare", "-rn", "ip", "link", "set", "lo", "up"], capture_output=True,
                               text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare -rn failed: {exc}"
    if probe.returncode != 0:
        return f"unshare -rn is not permitted here: {probe.stderr.strip()}"
    return None


def test_gateways_in_two_processes_over_udp_multicast() -> None:
    reason = namespace_unavailable()
    if reason is not None:
        pytest.skip(f"network namespaces unavailable (udp_multicast is never tried on the host network): "
                    f"{reason}")
    run = subprocess.run(["unshare", "-rn", sys.executable, str(PEER), "fsw"], capture_output=True, text=True,
                         timeout=90, cwd=Path(__file__).parents[2])
    assert run.returncode == 0, run.stderr
    report = json.loads(run.stdout.strip().splitlines()[-1])
    received = report["received"]
    assert set(received) == {"wheels", "steering", "imu", "motors"}
    assert received["wheels"]["positions_rad"] == pytest.approx([1.0, 2.0, 3.0, -1.0, -2.0, -3.0], abs=1e-4)
    assert received["steering"]["angles_rad"] == pytest.approx([0.5, 0.5, 0.0, 0.0, -0.5, -0.5], abs=1e-4)
    assert received["imu"]["gyro"] == pytest.approx([0.0, 0.0, 0.15], abs=1e-4)
    assert received["motors"]["currents_a"] == pytest.approx([2.0] * 6, abs=1e-3)
    assert report["rejected"] == 0 and report["child_exit"] == 0
    hardware = report["hardware"]
    assert hardware["rejected"] == 0 and hardware["tx_frames"] > 0
    command = hardware["commands"][0]
    assert (command["mode"], command["command_id"]) == ("point_turn", 42)
    assert command["turn_rate_rad_s"] == pytest.approx(0.15, abs=5e-4)
