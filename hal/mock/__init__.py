"""Scriptable fakes of every device (and, in emulators/, chip and protocol emulations).

Every fake runs on the board's clock, accepts injected inputs and faults, and keeps a
timestamped history of every output it was given, for tests to read.
"""
DRIVERS = {
    ("clock", "virtual"): ("hal.clocks:VirtualClock", None),
    ("clock", "monotonic"): ("hal.clocks:MonotonicClock", None),
    ("camera", "mock"): ("hal.mock.devices:MockCamera", "hal.mock.devices:MockCameraSettings"),
    ("drive", "mock"): ("hal.mock.devices:MockDrive", None),
    ("gyro", "mock"): ("hal.mock.devices:MockGyro", "hal.mock.devices:MockGyroSettings"),
    ("haptic", "mock"): ("hal.mock.devices:MockHaptic", None),
    ("cane", "mock"): ("hal.mock.devices:MockCane", "hal.mock.devices:MockCaneSettings"),
    ("speech_out", "mock"): ("hal.mock.devices:MockSpeechOut", None),
    ("speech_in", "mock"): ("hal.mock.devices:MockSpeechIn", None),
    ("gps", "mock"): ("hal.mock.devices:MockGps", None),
    ("battery", "mock"): ("hal.mock.devices:MockBattery", "hal.mock.devices:MockBatterySettings"),
}
