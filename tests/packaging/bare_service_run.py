"""Run ``controller-service run`` on a virtual bus against a scripted drive, in one process, and
print what happened as JSON (used by test_bare_install.py with the bare install's interpreter).

    python bare_service_run.py CONFIG CYCLES

The drive (a thread) waits for the controller's heartbeat, then for CYCLES cycles sends one
encoder frame (constant wheel speeds) and, every 10th cycle, a pose frame, and waits for the
torque frame that answers it; then it sends SIGTERM to this process, whose main thread runs the
service's own command line. Only the bare install's packages are used: the protocol to script
the drive, the service to answer it.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading

import can

from can_protocol import CanProtocol, ControllerHeartbeat, EncoderFeedback, PoseMeasurement, TorqueCommand
from controller_service.cli import main as service_main

CHANNEL = "bare-install"
LAB_MODULES = ("numpy", "matplotlib", "fmpy", "pythonfmu", "fmu_plant", "robot_hil", "robot_sim", "tqdm")


def drive(cycles: int, result: dict[str, object]) -> None:
    protocol = CanProtocol()
    sender, receiver = protocol.sender(), protocol.receiver()
    answered = nonzero = 0
    states: set[int] = set()
    with can.Bus(interface="virtual", channel=CHANNEL) as bus:
        while True:  # the service is up once its first heartbeat arrives
            msg = bus.recv(10.0)
            if msg is None:
                result["error"] = "no heartbeat from the service within 10 s"
                os.kill(os.getpid(), signal.SIGTERM)
                return
            decoded = receiver.decode(msg)
            if decoded is not None and isinstance(decoded.value, ControllerHeartbeat):
                break
        for k in range(cycles):
            if k % 10 == 0:
                bus.send(sender.encode(PoseMeasurement(0.01 * k * 1e-3, 0.25, 0.0)))
            bus.send(sender.encode(EncoderFeedback(1.0, 1.0)))
            while (msg := bus.recv(5.0)) is not None:
                decoded = receiver.decode(msg)
                value = None if decoded is None else decoded.value
                if isinstance(value, ControllerHeartbeat):
                    states.add(value.state)
                elif isinstance(value, TorqueCommand):
                    answered += 1
                    nonzero += value.tau_right_Nm != 0.0 or value.tau_left_Nm != 0.0
                    break
    result.update(answered=answered, nonzero=nonzero, heartbeat_states=sorted(states))
    os.kill(os.getpid(), signal.SIGTERM)


def run(config: str, cycles: int) -> dict[str, object]:
    result: dict[str, object] = {}
    thread = threading.Thread(target=drive, args=(cycles, result), daemon=True)
    thread.start()
    rc = service_main(["run", "--config", config, "-i", "virtual", "-c", CHANNEL, "--log-level", "warning"])
    thread.join(10.0)
    result.update(rc=rc, lab_modules_loaded=sorted(m for m in LAB_MODULES if m in sys.modules))
    return result


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1], int(sys.argv[2]))))
