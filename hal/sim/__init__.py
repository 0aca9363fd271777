"""The simulated world as a HAL backend: renderer, kinematics, the user on the cane, scenarios.

Select it in a board file with driver = "sim" for the clock and every device (boards/sim.toml).
The sim clock owns the World (ctx.shared["world"], Hal.extras["world"]); the devices read and
drive it. Nothing in robotapp except simrun.py (the scorecard) may look at the world.
"""
DRIVERS = {
    ("clock", "sim"): ("hal.sim.devices:SimClock", "hal.sim.devices:SimClockSettings"),
    ("camera", "sim"): ("hal.sim.devices:SimCamera", "hal.sim.devices:SimCameraSettings"),
    ("drive", "sim"): ("hal.sim.devices:SimDrive", "hal.sim.devices:SimDriveSettings"),
    ("gyro", "sim"): ("hal.sim.devices:SimGyro", "hal.sim.devices:SimGyroSettings"),
    ("haptic", "sim"): ("hal.sim.devices:SimHaptic", None),
    ("cane", "sim"): ("hal.sim.devices:SimCane", "hal.sim.devices:SimCaneSettings"),
    ("speech_out", "sim"): ("hal.sim.devices:SimSpeechOut", None),
    ("speech_in", "sim"): ("hal.sim.speech:SimSpeechIn", "hal.sim.speech:SimSpeechInSettings"),
    ("gps", "sim"): ("hal.sim.devices:SimGps", "hal.sim.devices:SimGpsSettings"),
    ("battery", "sim"): ("hal.sim.devices:SimBattery", "hal.sim.devices:SimBatterySettings"),
}
