"""`robotapp check --probe` on a board whose I2C chips sit on the fake bus and whose servos
sit on the Dynamixel emulator: what answered, and what did not and why."""
from __future__ import annotations

import smbus2

from hal.clocks import VirtualClock
from hal.mock.emulators.dynamixel import DynamixelEmulator, EmulatedServo
from hal.mock.emulators.i2c import I2CBus, Drv2605l, Ina219, Mcp23017, Mpu6050
from robotapp.commands.check import probe_devices
from robotapp.config import parse_board


def test_probe_reports_identities_and_failures(monkeypatch):
    clock = VirtualClock()
    bus = I2CBus(clock)
    for chip in (Mpu6050(clock), Drv2605l(clock), Mcp23017(), Ina219()):
        bus.attach(chip)
    bus.detach(0x40)                                  # the INA219 is not fitted
    monkeypatch.setattr(smbus2, "SMBus", bus.smbus)
    emu = DynamixelEmulator([EmulatedServo(1), EmulatedServo(2, model_number=1020)])
    try:
        board = {"clock": {"driver": "monotonic"}, "camera": {"driver": "mock"},
                 "drive": {"driver": "dynamixel", "port": emu.port},
                 "gyro": {"driver": "mpu6050", "calibration_samples": 10, "calibration_interval_s": 0.001},
                 "haptic": {"driver": "drv2605l"}, "cane": {"driver": "mcp23017"},
                 "speech_out": {"driver": "mock"}, "speech_in": {"driver": "mock"},
                 "battery": {"driver": "ina219"}}
        lines, failed = probe_devices(parse_board(board, "probe.toml"))
    finally:
        emu.close()
    text = "\n".join(lines)
    assert failed == 1
    assert "battery (ina219): NO ANSWER: DeviceDisconnected" in text and "errno 121" in text
    assert "who_am_i 0x68" in text and "chip DRV2605L" in text and "chip MCP23017" in text
    assert "XM430-W350" in text and "XL430-W250" in text
