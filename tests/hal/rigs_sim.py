"""Contract rigs for the sim backends (hal/sim/devices.py): every contract test of
test_contracts.py runs on them too (conftest imports every rigs_*.py).

Each rig builds the real SimClock on a small open-floor scenario written to tmp_path, so the
World steps on every rig.advance(), and opens one sim device on it. The setters change the
world's physical truth, never the device:
  gyro    the robot spins in place at the asked yaw rate (its wheels are commanded)
  cane    the simulated user lags behind (upper), pushes the handle in (lower) or lets go
  battery the pack's state of charge and the load the robot draws
  gps     the world is placed on the Earth at the asked position; no fix = indoors (no [gps])
and fail() schedules one of the sim's own fault kinds from now on (FAULT_EFFECTS /
BUS_FAULTS), so the failure takes the path a scenario fault takes.
"""
from __future__ import annotations

import dataclasses
import math

from hal.board import BuildContext
from hal.sim.scenario import FAULT_KINDS
from hal.sim.world import FaultWindow
from rigs import Rig, rig

FOREVER_NS = 1 << 62

# An open tiled floor with a far wall ahead (something for the camera to see) and two
# objects to the sides, far from every path a rig drives (straight ahead, circles < 1 m).
SCENARIO_TOML = """\
name = "contract-rig"
seed = 3
duration_s = 600
battery_fraction = 0.9

[user]
speed_schedule = [[0, 0.5]]   # the user's own pace, m/s: the cane rig drives above and below it

[floor]
texture = "tiles"

[gps]
origin_deg = [51.5007, -0.1246]
noise_m = 0.3

[[walls]]
points = [[40.0, -12.0], [40.0, 12.0]]
texture = "brick"
name = "far wall"

[[boxes]]
center = [4.0, -3.0]
size = [0.6, 0.4]
name = "crate"

[[cylinders]]
center = [4.0, 3.0]
name = "bin"
"""

# The cane rig's robot speeds, m/s, around the user's 0.5 m/s: faster, the user lags at the
# end of the handle's travel (upper switch); slower, the user walks into it (lower switch).
USER_LAGS_MPS = 1.0
USER_PUSHES_MPS = 0.2


def _sim_rig(request) -> Rig:
    from hal.sim.devices import SimClock, SimClockSettings
    path = request.getfixturevalue("tmp_path") / "contract-rig.toml"
    path.write_text(SCENARIO_TOML)
    ctx = BuildContext("<test>", options={"scenario": str(path)})
    clock = SimClock(SimClockSettings(), ctx)
    ctx.clock = clock
    r = Rig(clock)
    r.ctx = ctx                       # the context the SimClock put the world in
    r.world = ctx.shared["world"]
    return r


def _inject(r: Rig, kind: str) -> None:
    """Start the sim fault `kind` now, for good: the devices see it exactly as a scenario's
    [[faults]] entry (world.fault_active), and the world logs it as injected."""
    assert kind in FAULT_KINDS, kind
    r.world.faults.append(FaultWindow(kind, r.world.t_ns, FOREVER_NS))


def _drive_world(r: Rig, v_mps: float, omega_rps: float) -> None:
    """Command the simulated wheels (what the motor controller executes) without a Drive
    device: the robot then really moves and turns in the world."""
    r.world.command_wheels(*r.world.drive.wheel_velocities(v_mps, omega_rps))


@rig("gyro", "sim")
def sim_gyro(request):
    from hal.sim.devices import SimGyro, SimGyroSettings
    r = _sim_rig(request)
    r.dev = SimGyro(SimGyroSettings(), r.ctx)
    r.set_yaw_rate = lambda rps: _drive_world(r, 0.0, rps)      # spin in place
    r.fail = lambda: _inject(r, "gyro-disconnect")
    return r


@rig("drive", "sim")
def sim_drive(request):
    from hal.sim.devices import SimDrive, SimDriveSettings
    r = _sim_rig(request)
    r.dev = SimDrive(SimDriveSettings(), r.ctx)
    r.fail = lambda: _inject(r, "drive-disconnect")
    return r


@rig("camera", "sim")
def sim_camera(request):
    from hal.sim.devices import SimCamera, SimCameraSettings
    r = _sim_rig(request)
    r.dev = SimCamera(SimCameraSettings(width=160, height=120), r.ctx)
    r.fail = lambda: _inject(r, "camera-disconnect")
    return r


@rig("cane", "sim")
def sim_cane(request):
    from hal.sim.devices import SimCane, SimCaneSettings
    r = _sim_rig(request)
    r.dev = SimCane(SimCaneSettings(), r.ctx)
    w = r.world

    def set_inputs(upper: bool, lower: bool, grip: bool) -> None:
        # The sim's switches are the ends of the handle's travel, closed by the user's hand:
        # both at once, or one without a hand on the grip, cannot happen in the sim.
        if upper and lower:
            raise ValueError("the handle cannot be at both ends of its travel")
        if (upper or lower) and not grip:
            raise ValueError("in the sim only the user's hand moves the handle to a limit switch")
        now = w.t_ns
        if grip:          # the user takes the handle: end every grip release, now
            w.grip_windows = [(a, min(b, now)) for a, b in w.grip_windows]
        else:             # the user lets go (the scenario's grip-release script, open-ended)
            w.grip_windows.append((now, FOREVER_NS))
        speed = USER_LAGS_MPS if upper else USER_PUSHES_MPS if lower else 0.0
        _drive_world(r, speed, 0.0)   # standing, the handle settles mid-travel
    r.set_inputs = set_inputs
    r.fail = lambda: _inject(r, "cane-disconnect")
    return r


@rig("haptic", "sim")
def sim_haptic(request):
    from hal.settings import HapticSettings
    from hal.sim.devices import SimHaptic
    r = _sim_rig(request)
    r.dev = SimHaptic(HapticSettings(), r.ctx)
    w = r.world
    # what the world records as the motor's drive and the patterns felt in the handle
    r.drive_level = lambda: w.haptic_levels[-1][1] if w.haptic_levels else 0.0
    r.pattern_seen = lambda name: any(n == name for _, n in w.haptic_patterns)
    return r


@rig("gps", "sim")
def sim_gps(request):
    from hal.sim.devices import SimGps, SimGpsSettings
    r = _sim_rig(request)
    r.dev = SimGps(SimGpsSettings(), r.ctx)
    w = r.world
    outdoors = w.sc.gps

    def set_fix(lat_deg: float, lon_deg: float) -> None:
        # place the world on the Earth so that where the robot stands is (lat, lon)
        x, y, _ = w.pose_at(w.t_ns)
        lat0 = lat_deg - y / 111_320.0
        lon0 = lon_deg - x / (111_320.0 * math.cos(math.radians(lat0)))
        w.sc = dataclasses.replace(w.sc, gps=dataclasses.replace(outdoors, origin_deg=(lat0, lon0)))
    r.set_fix = set_fix
    r.set_no_fix = lambda: setattr(w, "sc", dataclasses.replace(w.sc, gps=None))   # indoors: no sky
    r.fail = lambda: _inject(r, "serial-garbage")        # the receiver's serial link delivers garbage
    return r


@rig("battery", "sim")
def sim_battery(request):
    from hal.sim.devices import SimBattery, SimBatterySettings
    r = _sim_rig(request)
    r.dev = SimBattery(SimBatterySettings(), r.ctx)
    w, s = r.world, r.dev.settings

    def set_battery(voltage_v: float, current_a: float) -> None:
        # terminal voltage = open-circuit voltage (from the charge) - internal resistance * current
        ocv_v = voltage_v + s.internal_ohm * current_a
        fraction = (ocv_v - s.empty_v) / (s.full_v - s.empty_v)
        if not 0.0 <= fraction <= 1.0:
            raise ValueError(f"{voltage_v} V at {current_a} A is outside the pack's {s.empty_v}..{s.full_v} V")
        w.battery_fraction = fraction
        # the robot standing draws this load (its motors draw nothing), from now on
        w.idle_w = w.power_w = current_a * ocv_v
    r.set_battery = set_battery
    r.fail = lambda: _inject(r, "i2c-error")             # the INA219-class monitor NACKs
    r.reports_voltage = True
    return r
