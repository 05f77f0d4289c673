"""One side of the cross-process CAN test over python-can's udp_multicast interface.

Run only inside a fresh network namespace that has nothing but loopback (`unshare -rn python
udp_peer.py fsw`): it refuses to run otherwise, so no multicast ever reaches the host network. The `fsw`
side sets up loopback and a multicast route, opens its gateway, starts the `hardware` side as a child
process (same namespace), waits for every sensor message, answers with a locomotion command and prints a
JSON report of what each side received.
"""

from __future__ import annotations

import json
import select
import socket
import subprocess
import sys
import time
from typing import Any

from bus.can.gateway import CanGateway
from fsw.messages import encode_json
from fsw.msgs.vehicle import ImuSample, LocomotionCommand, MotorStatus, SteeringAngles, WheelEncoders
from fsw.testing import ComponentHarness

GROUP = "239.74.163.2"
PORT = 43117
DEADLINE_S = 20.0
SENSOR_PORTS = ("wheels", "steering", "imu", "motors")
COMMAND = LocomotionCommand(mode="point_turn", turn_rate_rad_s=0.15, command_id=42)


def isolated() -> bool:
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def gateway_harness(role: str) -> ComponentHarness:
    params = {"interface": "udp_multicast", "channel": GROUP, "udp_port": PORT, "role": role}
    h = ComponentHarness(CanGateway, params=params, rate_hz=50, name=f"{role}_gw")
    h.step()
    if h.runner.last_error:
        raise RuntimeError(h.runner.last_error)
    return h


def wait_readable(h: ComponentHarness, timeout_s: float) -> None:
    component = h.component
    assert isinstance(component, CanGateway)
    select.select([component.fileno()], [], [], timeout_s)


def as_json(msg: Any) -> Any:
    return json.loads(encode_json(msg))


def hardware_side() -> dict[str, Any]:
    h = gateway_harness("hardware")
    deadline = time.monotonic() + DEADLINE_S
    next_send = 0.0
    sample = 0
    while time.monotonic() < deadline and not h.outputs("locomotion_cmd"):
        if time.monotonic() >= next_send:
            h.send("wheels_in", WheelEncoders(positions_rad=[1.0, 2.0, 3.0, -1.0, -2.0, -3.0],
                                              speeds_rad_s=[0.25] * 6))
            h.send("steering_in", SteeringAngles(angles_rad=[0.5, 0.5, 0.0, 0.0, -0.5, -0.5]))
            h.send("imu_in", ImuSample(gyro=(0.0, 0.0, 0.15), accel=(0.0, 0.0, 3.71), counter=sample))
            h.send("motors_in", MotorStatus(currents_a=[2.0] * 6, stalled=[False] * 6))
            sample += 1
            next_send = time.monotonic() + 0.2
        wait_readable(h, 0.05)
        h.step()
    component = h.component
    assert isinstance(component, CanGateway)
    component.close()
    return {"commands": [as_json(m) for m in h.outputs("locomotion_cmd")],
            "rejected": h.telemetry("rejected")[-1], "tx_frames": h.telemetry("tx_frames")[-1]}


def fsw_side() -> dict[str, Any]:
    subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
    subprocess.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
    h = gateway_harness("fsw")
    child = subprocess.Popen([sys.executable, __file__, "hardware"], stdout=subprocess.PIPE, text=True)
    deadline = time.monotonic() + DEADLINE_S
    while time.monotonic() < deadline and not all(h.outputs(p) for p in SENSOR_PORTS):
        wait_readable(h, 0.05)
        h.step()
    h.send("locomotion_cmd_in", COMMAND)
    h.step()
    out, _ = child.communicate(timeout=DEADLINE_S + 10)
    component = h.component
    assert isinstance(component, CanGateway)
    component.close()
    return {"received": {p: as_json(h.outputs(p)[0]) for p in SENSOR_PORTS if h.outputs(p)},
            "rejected": h.telemetry("rejected")[-1], "child_exit": child.returncode,
            "hardware": json.loads(out) if out.strip() else None}


def main() -> int:
    if not isolated():
        print("refusing to run: this network namespace has interfaces other than loopback", file=sys.stderr)
        return 3
    report = fsw_side() if sys.argv[1:] == ["fsw"] else hardware_side()
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
