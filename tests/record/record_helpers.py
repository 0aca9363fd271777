"""Helpers for the recorder and replay tests (a module name of its own: conftest is shared)."""
from __future__ import annotations

from hal.board import build_hal
from hal.errors import DeviceDisconnected, DeviceTimeout
from robotapp.app import App
from robotapp.config import load_board

MS = 1_000_000


def eventful_app(board="mock"):
    """The mock robot with something happening: the user says go, a gyro unplug (a latched
    fault, spoken), go again, wheel commands timing out, a released grip, a word it does not know."""
    config = load_board(board)
    hal = build_hal(config.devices, config.path)
    app = App(hal, config)
    t0 = hal.clock.now_ns()
    hal.speech_in.say(t0 + 300 * MS, "go")
    hal.gyro.inject_fault(t0 + 2000 * MS, t0 + 2400 * MS, DeviceDisconnected("gyro", "unplugged"))
    hal.speech_in.say(t0 + 3000 * MS, "go")
    # Wheel commands time out for a moment while moving (an output error the replay must
    # reproduce: the robot's handling of it depends on it).
    orig = hal.drive.set_wheel_velocities

    def flaky(left_rps, right_rps):
        if t0 + 500 * MS <= hal.clock.now_ns() < t0 + 600 * MS:
            raise DeviceTimeout("drive", "no status packet")
        orig(left_rps, right_rps)
    hal.drive.set_wheel_velocities = flaky
    hal.cane.set_state(t0 + 4000 * MS, grip=False)
    hal.cane.set_state(t0 + 5000 * MS, grip=True)
    hal.speech_in.say(t0 + 5500 * MS, "banana")
    hal.battery.fraction = 0.15
    return app, hal
