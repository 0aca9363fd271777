"""The sim devices: each reads or drives the World the sim clock owns (ctx.shared["world"]).

Samples are taken at their device's period boundaries from the world's interpolated state,
stamped with that boundary's time; faults from the scenario script or `--fault` change what
a device delivers (see FAULT_EFFECTS), exactly where a real device would show them.
"""
from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass

import numpy as np

from hal.clocks import VirtualClock
from hal.errors import ConfigError, DeviceBadData, DeviceDisconnected, DeviceError, DeviceTimeout
from hal.interfaces import (BatterySample, CameraInfo, CaneSample, EncoderSample, Frame, GpsFix, GyroSample,
                            HapticPattern, PRIORITY_INFO)
from hal.mock.devices import History
from hal.schema import setting
from hal.settings import (BatterySettings, CameraSettings, CaneSettings, ClockSettings, DriveSettings, GpsSettings,
                          GyroSettings, HapticSettings, SpeechOutSettings, camera_info)
from hal.sim.render import CameraModel, FrameTruth, Renderer
from hal.sim.scenario import load_scenario
from hal.sim.world import World, _H_AL, _H_AR, _H_OM, _H_V

# What each fault kind does, for the README and the report.
FAULT_EFFECTS = {
    "camera-freeze": "the camera keeps delivering frames (new seq and time) with the image frozen bit for bit",
    "camera-stall": "the camera delivers no new frame (the newest one ages)",
    "camera-disconnect": "Camera.latest raises DeviceDisconnected",
    "camera-garbage": "frames arrive blank (all zero, a failed transfer)",
    "encoder-stuck": "encoder samples keep coming with the counts frozen and zero speed",
    "encoder-glitch": "every 7th encoder sample jumps by 300 rad on the left wheel",
    "drive-disconnect": "every Drive call raises DeviceDisconnected; the motor controller's watchdog stops the wheels",
    "gyro-stuck": "gyro samples keep coming with the rates frozen bit for bit",
    "gyro-noise": "gyro noise of 0.6 rad/s standard deviation",
    "gyro-disconnect": "Gyro.read raises DeviceDisconnected",
    "grip-release": "the user lets go of the handle (grip sensor open, the user stops)",
    "cane-disconnect": "Cane.read raises DeviceDisconnected",
    "slip": "the wheels slip: the ground moves at half the wheel speed",
    "battery-low": "the battery reports 5 percent",
    "loop-stall": "every camera read blocks for 60 ms (the tick overruns)",
}
LOOP_STALL_NS = 60_000_000

# Faults of the hardware below a device, as the real backends surface them (hal/linux): the
# kind -> the roles it hits and the error each then raises. A drive fault also stops the
# wheels in the world (the servo bus watchdog / the autopilot's override timeout).
BUS_FAULTS = {
    "i2c-error": (("gyro", "cane", "haptic", "battery"),
                  lambda role: DeviceTimeout(role, "I2C transfer failed: [Errno 121] Remote I/O error")),
    "serial-garbage": (("drive", "gps"), lambda role: DeviceBadData(role, "garbage on the serial link (bad checksums)")),
    "servo-timeout": (("drive",), lambda role: DeviceTimeout(role, "no status packet from servo 1 within 20 ms")),
    "heartbeat-loss": (("drive",), lambda role: DeviceDisconnected(role, "autopilot heartbeat lost for 1.0 s")),
    "asr-crash": (("speech_in",), lambda role: DeviceError(role, "the recogniser worker died; restarting")),
    "tts-fail": (("speech_out",), lambda role: DeviceError(role, "espeak-ng exited with status 1")),
}
FAULT_EFFECTS.update({
    "i2c-error": "every I2C device (gyro, cane, haptic, battery) raises DeviceTimeout (errno 121)",
    "serial-garbage": "the serial links (drive, GPS) deliver garbage: DeviceBadData",
    "servo-timeout": "the wheel servos stop answering: DeviceTimeout; their bus watchdog stops them",
    "heartbeat-loss": "the autopilot's heartbeat is lost: DeviceDisconnected; its failsafe stops the wheels",
    "asr-crash": "the speech recogniser dies: SpeechIn.poll raises DeviceError until it restarts",
    "tts-fail": "speech synthesis fails: SpeechOut.say raises DeviceError",
})


def raise_bus_fault(world: "World", role: str, now_ns: int) -> None:
    for kind, (roles, make) in BUS_FAULTS.items():
        if role in roles and world.fault_active(kind, now_ns):
            raise make(role)


def _world(ctx) -> World:
    world = ctx.shared.get("world")
    if world is None:
        raise ConfigError(ctx.board_path, "clock.driver", "the sim devices need the sim clock (driver = \"sim\")")
    return world


def _stream(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


class _Periodic:
    role = "device"

    def __init__(self, ctx, rate_hz: float):
        self.world = _world(ctx)
        self.clock = ctx.clock
        self.period_ns = int(round(1e9 / rate_hz))
        self.closed = False

    def _now(self) -> int:
        if self.closed:
            raise DeviceError(self.role, "read after close")
        now = self.clock.now_ns()
        self.world.sync(now)
        return now

    def _index(self, now: int) -> int:
        return max(0, (now - self.world.t0_ns) // self.period_ns)

    def _t(self, idx: int) -> int:
        return self.world.t0_ns + idx * self.period_ns

    def close(self) -> None:
        self.closed = True


# ---------------------------------------------------------------- clock

@dataclass(frozen=True)
class SimClockSettings(ClockSettings):
    scenario: str = setting("doorway", doc="scenario name or file (robotapp sim --scenario overrides it)")
    seed: int | None = setting(None, ge=0, doc="default: the scenario's seed")
    realtime: bool = setting(False, doc="pace the sim to the wall clock")
    physics_step_ms: float = setting(5.0, gt=0, le=50, doc="world integration step")


class SimClock(VirtualClock):
    """The virtual clock that owns the world: every advance steps the physics to the new time.
    With realtime it sleeps to the wall clock and reads it, so ticks cost real time."""

    def __init__(self, settings: SimClockSettings, ctx):
        super().__init__(settings, ctx)
        opts = ctx.options or {}
        sc = load_scenario(opts.get("scenario") or settings.scenario)
        seed = opts.get("seed")
        if seed is None:
            seed = settings.seed if settings.seed is not None else sc.seed
        self.realtime = bool(opts.get("realtime", settings.realtime))
        self.world = World(sc, int(seed), self._now_ns, step_ns=int(settings.physics_step_ms * 1e6),
                           extra_faults=tuple(opts.get("faults", ())))
        ctx.shared["world"] = self.world
        self._start_ns = self._now_ns
        self._wall0: int | None = None
        self.on_advance(self.world.advance_to)

    def now_ns(self) -> int:
        if self.realtime and self._wall0 is not None:
            return max(self._now_ns, self._start_ns + (time.perf_counter_ns() - self._wall0))
        return self._now_ns

    def sleep_until_ns(self, t_ns: int) -> None:
        if not self.realtime:
            return super().sleep_until_ns(t_ns)
        if self._wall0 is None:      # the wall clock is anchored at the first sleep (after start-up)
            self._wall0 = time.perf_counter_ns() - (self._now_ns - self._start_ns)
        # Step the world and capture frames first, so the sim's own work happens while the
        # robot sleeps, as a real camera captures while the loop waits.
        super().sleep_until_ns(t_ns)
        while True:
            remaining = self._wall0 + (t_ns - self._start_ns) - time.perf_counter_ns()
            if remaining <= 0:
                break
            time.sleep(remaining / 1e9)
        super().sleep_until_ns(self.now_ns())

    def stall_ns(self, dt_ns: int) -> None:
        """A blocking call that takes dt_ns (fault injection)."""
        if self.realtime:
            time.sleep(dt_ns / 1e9)
        else:
            super().sleep_until_ns(self._now_ns + dt_ns)


# ---------------------------------------------------------------- camera

@dataclass(frozen=True)
class SimCameraSettings(CameraSettings):
    noise_std: float = setting(1.5, ge=0, le=50, doc="sensor noise, grey levels (standard deviation)")
    latency_ms: float = setting(0.0, ge=0, le=1000, doc="capture to delivery")


class SimCamera(_Periodic):
    TRUTH_KEPT = 16

    def __init__(self, settings: SimCameraSettings, ctx, role: str = "camera"):
        super().__init__(ctx, settings.fps)
        self.role = role
        self.settings = settings
        self._info = camera_info(settings)
        w = self.world
        sc = w.sc
        ceiling_m = sc.ceiling.height_m if sc.ceiling else (None if sc.outdoor else 2.6)
        ceiling_tex = sc.ceiling.texture if sc.ceiling else ("sky" if sc.outdoor else "ceiling")
        i = self._info
        model = CameraModel(i.width, i.height, i.fx, i.fy, i.cx, i.cy, tuple(i.distortion), settings.mount_x_m,
                            settings.mount_y_m, settings.mount_height_m, settings.pitch_down_deg, settings.noise_std)
        seed = int(_stream(w.seed, role).integers(1 << 31))
        self.renderer = Renderer(w.geom, model, ceiling_m=ceiling_m, ceiling_texture=ceiling_tex,
                                 person_texture="cloth", seed=seed)
        self.right = None
        if settings.stereo:
            rmodel = CameraModel(**{**model.__dict__, "lateral_m": -settings.baseline_m})
            self.right = Renderer(w.geom, rmodel, ceiling_m=ceiling_m, ceiling_texture=ceiling_tex,
                                  person_texture="cloth", seed=seed + 1)
        self.latency_ns = int(settings.latency_ms * 1e6)
        self._frame: Frame | None = None
        self._truth: dict[int, FrameTruth] = {}
        self._fault = role == "camera"        # the camera-* faults hit the forward camera
        w.cameras[role] = self
        # Like a real camera's capture thread, frames are made as time passes, not when the
        # loop asks: rendering costs the sim, never the robot's tick.
        self._captured: tuple[int, np.ndarray, np.ndarray | None, FrameTruth] | None = None
        # Paced to the wall clock, the frames are rendered in a child process (another core,
        # another interpreter), as a real camera captures on its own hardware; a frame not
        # finished by the tick that wants it is camera latency (hal/sim/render_proc.py).
        self._worker = None
        self._worker_error: DeviceError | None = None
        self._pending: dict[int, tuple] = {}     # frame index -> (pose, prev_pose, person_shift) asked of the worker
        if getattr(ctx.clock, "realtime", False):
            from hal.sim.render_proc import RenderProcess
            self._worker = RenderProcess(self.renderer, self.right, role=role)
        ctx.clock.on_advance(self._capture)

    def _frame_index(self, now_ns: int) -> int:
        return (now_ns - self.world.t0_ns - self.latency_ns) // self.period_ns

    def _capture(self, now_ns: int) -> None:
        idx = self._frame_index(now_ns)
        if idx < 0:
            return
        if self._worker is not None:
            try:
                self._request(idx)
            except DeviceError as exc:     # raised where the robot reads the camera, not in the clock
                self._worker_error = exc
            return
        if self._captured is None or self._captured[0] != idx:
            self._captured = (idx, *self.render_at(self.world.t0_ns + idx * self.period_ns, idx))

    def _scene_at(self, t_ns: int):
        """The robot's pose, its pose a frame earlier, the people and each person's motion
        since the previous frame, at t_ns: what a render and its truth need."""
        w = self.world
        t_prev = t_ns - self.period_ns
        now_pos, prev_pos = w.person_positions(t_ns), w.person_positions(t_prev)
        shift = {pid: (float(p[0] - prev_pos[pid][0]), float(p[1] - prev_pos[pid][1]))
                 for pid, p in now_pos.items() if pid in prev_pos}
        return w.pose_at(t_ns), w.pose_at(t_prev), w.people_for_render(t_ns), shift

    def _request(self, idx: int) -> None:
        """Ask the render process for frame idx (once)."""
        delivered = self._frame.seq if self._frame is not None else -1
        if idx <= delivered or self._worker.requested(idx):
            return
        pose, prev_pose, people, shift = self._scene_at(self.world.t0_ns + idx * self.period_ns)
        if self._worker.submit(idx, pose, people):
            self._pending[idx] = (pose, prev_pose, shift)
        for k in [k for k in self._pending if k <= delivered]:
            del self._pending[k]

    def _from_worker(self, idx: int):
        """The newest frame the render process finished at or before idx that was not yet
        delivered: (seq, t_cap, gray, right, truth), or None."""
        if self._worker_error is not None:
            raise self._worker_error
        try:
            self._request(idx)
            key = self._worker.newest_done(idx)
            delivered = self._frame.seq if self._frame is not None else -1
            if key is None or key <= delivered:
                self._worker.drop(delivered)
                return None
            arrays = self._worker.take(key)
        except DeviceError as exc:
            self._worker_error = exc
            raise
        pose, prev_pose, shift = self._pending.pop(key)
        t_cap = self.world.t0_ns + key * self.period_ns
        truth = FrameTruth(key, t_cap, pose, prev_pose, arrays["depth"], arrays["obj"], shift, self.renderer)
        return key, t_cap, arrays["gray"], arrays.get("right"), truth

    def close(self) -> None:
        super().close()
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    @property
    def info(self) -> CameraInfo:
        return self._info

    def truth(self, seq: int) -> FrameTruth | None:
        return self._truth.get(seq)

    def render_at(self, t_ns: int, seq: int = -1) -> tuple[np.ndarray, np.ndarray | None, FrameTruth]:
        """Render the world as this camera sees it at t_ns (the truth is kept by seq)."""
        pose, prev_pose, people, shift = self._scene_at(t_ns)
        gray, depth, obj = self.renderer.render(pose, people)
        right = self.right.render(pose, people)[0] if self.right is not None else None
        truth = FrameTruth(seq, t_ns, pose, prev_pose, depth, obj, shift, self.renderer)
        return gray, right, truth

    def latest(self) -> Frame | None:
        now = self._now()
        w = self.world
        if self._fault:
            if w.fault_active("camera-disconnect", now):
                raise DeviceDisconnected(self.role, "the USB camera is gone")
            if w.fault_active("loop-stall", now):
                self.clock.stall_ns(LOOP_STALL_NS)
                now = self._now()
        idx = self._frame_index(now)
        if idx < 0:
            return None
        if self._fault and w.fault_active("camera-stall", now):
            idx = min(idx, max(0, (w.fault_start("camera-stall", now) - w.t0_ns - self.latency_ns) // self.period_ns))
        if self._frame is not None and self._frame.seq == idx:
            return self._frame
        t_cap = w.t0_ns + idx * self.period_ns
        if self._fault and w.fault_active("camera-freeze", now) and self._frame is not None:
            self._frame = Frame(t_cap, idx, self._frame.gray, right_gray=self._frame.right_gray)
            return self._frame
        if self._fault and w.fault_active("camera-garbage", now):
            blank = np.zeros((self._info.height, self._info.width), np.uint8)
            self._frame = Frame(t_cap, idx, blank, right_gray=blank if self.right else None)
            return self._frame
        if self._worker is not None:
            got = self._from_worker(idx)
            if got is None:
                return self._frame            # the newest frame is still being made: latency
            idx, t_cap, gray, right, truth = got
        elif self._captured is not None and self._captured[0] == idx:
            _, gray, right, truth = self._captured
        else:
            gray, right, truth = self.render_at(t_cap, idx)
        self._truth[idx] = truth
        while len(self._truth) > self.TRUTH_KEPT:
            del self._truth[next(iter(self._truth))]
        self._frame = Frame(t_cap, idx, gray, right_gray=right)
        return self._frame


# ---------------------------------------------------------------- drive

@dataclass(frozen=True)
class SimDriveSettings(DriveSettings):
    motor_lag_s: float = setting(0.08, ge=0, le=2, doc="time constant of the wheel speed")
    max_wheel_accel_rps2: float = setting(40.0, gt=0, doc="wheel angular acceleration limit")
    encoder_ticks_per_rev: int = setting(4096, ge=16)
    encoder_rate_hz: float = setting(100.0, gt=0, le=2000)
    slip: float = setting(0.0, ge=0, lt=1, doc="share of wheel speed lost to the ground, always")
    footprint_offset_m: float = setting(0.0, doc="footprint centre ahead of the wheel axle")
    body_height_m: float = setting(1.0, gt=0, doc="obstacles starting above this do not touch the robot")


class SimDrive(_Periodic):
    role = "drive"

    def __init__(self, settings: SimDriveSettings, ctx):
        super().__init__(ctx, settings.encoder_rate_hz)
        self.settings = settings
        self.world.attach_drive(settings)
        self.commands = History()          # (t_ns, (left_rps, right_rps))
        self.q_rad = 2 * math.pi / settings.encoder_ticks_per_rev
        self._last: EncoderSample | None = None
        self._stuck: tuple[float, float] | None = None

    def _bus(self) -> int:
        now = self._now()
        if self.world.fault_active("drive-disconnect", now):
            raise DeviceDisconnected("drive", "the motor controller does not answer")
        raise_bus_fault(self.world, "drive", now)
        return now

    def set_wheel_velocities(self, left_rps: float, right_rps: float) -> None:
        now = self._bus()
        lim = self.settings.max_wheel_rps
        cmd = (max(-lim, min(lim, float(left_rps))), max(-lim, min(lim, float(right_rps))))
        self.world.command_wheels(*cmd)
        self.commands.append(now, cmd)

    def set_velocity(self, v_mps: float, omega_rps: float) -> None:
        self.set_wheel_velocities(*self.settings.wheel_velocities(v_mps, omega_rps))

    def stop(self) -> None:
        now = self._bus()
        self.world.command_wheels(0.0, 0.0)
        self.commands.append(now, (0.0, 0.0))

    def _counts(self, t_ns: int) -> tuple[float, float]:
        r = self.world.state_at(t_ns)
        q = self.q_rad
        return math.floor(r[_H_AL] / q) * q, math.floor(r[_H_AR] / q) * q

    def read_encoders(self) -> EncoderSample | None:
        now = self._bus()
        idx = self._index(now)
        if self._last is not None and self._last.seq == idx:
            return self._last
        t = self._t(idx)
        w = self.world
        if w.fault_active("encoder-stuck", now):
            if self._stuck is None:
                self._stuck = (self._last.left_rad, self._last.right_rad) if self._last else (0.0, 0.0)
            self._last = EncoderSample(t, idx, self._stuck[0], self._stuck[1], 0.0, 0.0)
            return self._last
        self._stuck = None
        left, right = self._counts(t)
        pl, pr = self._counts(t - self.period_ns)
        dt = self.period_ns / 1e9
        if w.fault_active("encoder-glitch", now) and idx % 7 == 0:
            left += 300.0
        self._last = EncoderSample(t, idx, left, right, (left - pl) / dt, (right - pr) / dt)
        return self._last


# ---------------------------------------------------------------- gyro

@dataclass(frozen=True)
class SimGyroSettings(GyroSettings):
    rate_hz: float = setting(100.0, gt=0, le=2000)
    bias_rps: float = setting(0.003, doc="constant yaw-rate bias")
    noise_rps: float = setting(0.004, ge=0, doc="white noise per sample, standard deviation")
    accel_noise_mps2: float = setting(0.05, ge=0)


class SimGyro(_Periodic):
    role = "gyro"

    def __init__(self, settings: SimGyroSettings, ctx):
        super().__init__(ctx, settings.rate_hz)
        self.settings = settings
        rng = _stream(self.world.seed, "gyro")
        self._noise = rng.standard_normal((65536, 4))
        self._last: GyroSample | None = None
        self._stuck: GyroSample | None = None

    def read(self) -> GyroSample | None:
        now = self._now()
        w = self.world
        if w.fault_active("gyro-disconnect", now):
            raise DeviceDisconnected("gyro", "no answer on the I2C bus")
        raise_bus_fault(w, "gyro", now)
        idx = self._index(now)
        if self._last is not None and self._last.seq == idx:
            return self._last
        t = self._t(idx)
        if w.fault_active("gyro-stuck", now) and self._last is not None:
            self._stuck = self._stuck or self._last
            s = self._stuck
            self._last = GyroSample(t, idx, s.yaw_rate_rps, s.rates_rps, s.accel_mps2)
            return self._last
        self._stuck = None
        s = self.settings
        n = self._noise[idx % len(self._noise)]
        row = w.state_at(t)
        prev = w.state_at(t - self.period_ns)
        sigma = s.noise_rps + (0.6 if w.fault_active("gyro-noise", now) else 0.0)
        yaw = float(row[_H_OM]) + s.bias_rps + sigma * n[0]
        ax = (float(row[_H_V]) - float(prev[_H_V])) / (self.period_ns / 1e9) + s.accel_noise_mps2 * n[1]
        ay = float(row[_H_V] * row[_H_OM]) + s.accel_noise_mps2 * n[2]
        az = 9.81 + s.accel_noise_mps2 * n[3]
        self._last = GyroSample(t, idx, yaw, (s.noise_rps * n[2], s.noise_rps * n[3], yaw), (ax, ay, az))
        return self._last


# ---------------------------------------------------------------- cane, haptic, speech

@dataclass(frozen=True)
class SimCaneSettings(CaneSettings):
    rate_hz: float = setting(100.0, gt=0, le=2000)


class SimCane(_Periodic):
    role = "cane"

    def __init__(self, settings: SimCaneSettings, ctx):
        super().__init__(ctx, settings.rate_hz)
        self._last: CaneSample | None = None

    def read(self) -> CaneSample | None:
        now = self._now()
        w = self.world
        if w.fault_active("cane-disconnect", now):
            raise DeviceDisconnected("cane", "the handle's cable is unplugged")
        raise_bus_fault(w, "cane", now)
        idx = self._index(now)
        # one sample per seq: a repeated seq must be a repeated sample (hal.interfaces)
        if self._last is None or self._last.seq != idx:
            self._last = CaneSample(self._t(idx), idx, w.upper, w.lower, w.user_grip)
        return self._last


class SimHaptic:
    role = "haptic"

    def __init__(self, settings: HapticSettings, ctx):
        self.world = _world(ctx)
        self.clock = ctx.clock
        self.levels = History()
        self.patterns = History()
        self._level = 0.0
        self.closed = False

    def set_intensity(self, level: float) -> None:
        raise_bus_fault(self.world, "haptic", self.clock.now_ns())
        level = min(1.0, max(0.0, float(level)))
        if level != self._level or not len(self.levels):
            now = self.clock.now_ns()
            self.levels.append(now, level)
            self.world.haptic_levels.append((now, level))
            self._level = level

    def play(self, pattern: HapticPattern) -> None:
        now = self.clock.now_ns()
        raise_bus_fault(self.world, "haptic", now)
        self.patterns.append(now, pattern.name)
        self.world.haptic_patterns.append((now, pattern.name))

    def off(self) -> None:
        self.set_intensity(0.0)

    def close(self) -> None:
        self.off()
        self.closed = True


class SimSpeechOut:
    """Records what was said; 'speaks' for as long as the words take at the set rate."""
    role = "speech_out"

    def __init__(self, settings: SpeechOutSettings, ctx):
        self.world = _world(ctx)
        self.clock = ctx.clock
        self.settings = settings
        self.spoken = History()
        self._until_ns = 0
        self.closed = False

    def say(self, text: str, priority: int = PRIORITY_INFO) -> None:
        now = self.clock.now_ns()
        raise_bus_fault(self.world, "speech_out", now)
        self.spoken.append(now, (text, priority))
        self.world.spoken.append((now, text, priority))
        self._until_ns = now + int(max(1, len(text.split())) * 60e9 / self.settings.rate_wpm) + 200_000_000

    def is_speaking(self) -> bool:
        return self.clock.now_ns() < self._until_ns

    def set_volume(self, level: float) -> None:
        raise_bus_fault(self.world, "speech_out", self.clock.now_ns())
        self.volume = min(1.0, max(0.0, float(level)))

    def cancel(self) -> None:
        self._until_ns = 0

    def texts(self) -> list[str]:
        return [t for t, _ in self.spoken.values()]

    def close(self) -> None:
        self.closed = True


# SpeechIn (the user's voice through espeak-ng and the real recogniser): hal/sim/speech.py


# ---------------------------------------------------------------- gps, battery

@dataclass(frozen=True)
class SimGpsSettings(GpsSettings):
    rate_hz: float = setting(1.0, gt=0, le=20)


class SimGps(_Periodic):
    """Fixes only where the scenario has [gps] (outdoors): truth plus a random walk and noise."""
    role = "gps"

    def __init__(self, settings: SimGpsSettings, ctx):
        super().__init__(ctx, settings.rate_hz)
        self._rng = _stream(self.world.seed, "gps")
        self._walk = np.zeros(2)
        self._idx = -1
        self._last: GpsFix | None = None

    def read(self) -> GpsFix | None:
        now = self._now()
        raise_bus_fault(self.world, "gps", now)
        spec = self.world.sc.gps
        if spec is None:
            return None
        idx = self._index(now)
        if idx == self._idx:
            return self._last
        while self._idx < idx:          # the random walk advances once per fix, deterministically
            self._idx += 1
            self._walk = 0.95 * self._walk + self._rng.normal(0, spec.noise_m * 0.3, 2)
        t = self._t(idx)
        x, y, _ = self.world.pose_at(t)
        ex, ey = self._walk + self._rng.normal(0, spec.noise_m * 0.5, 2)
        lat0, lon0 = spec.origin_deg
        lat = lat0 + (y + ey) / 111_320.0
        lon = lon0 + (x + ex) / (111_320.0 * math.cos(math.radians(lat0)))
        self._last = GpsFix(t, idx, lat, lon, 20.0, spec.hdop, 1, spec.satellites)
        return self._last


@dataclass(frozen=True)
class SimBatterySettings(BatterySettings):
    capacity_wh: float = setting(60.0, gt=0)
    full_v: float = setting(12.6, gt=0)
    empty_v: float = setting(10.5, gt=0)
    internal_ohm: float = setting(0.08, ge=0)
    idle_w: float = setting(12.0, ge=0, doc="computer, camera and sensors")
    motor_w_per_rps: float = setting(0.5, ge=0, doc="motor power per rad/s of each wheel")
    rate_hz: float = setting(2.0, gt=0, le=100)


class SimBattery(_Periodic):
    role = "battery"

    def __init__(self, settings: SimBatterySettings, ctx):
        super().__init__(ctx, settings.rate_hz)
        self.settings = settings
        w = self.world
        w.battery_capacity_wh, w.idle_w, w.motor_w_per_rps = settings.capacity_wh, settings.idle_w, settings.motor_w_per_rps
        self._last: BatterySample | None = None

    def read(self) -> BatterySample | None:
        now = self._now()
        w = self.world
        raise_bus_fault(w, "battery", now)
        idx = self._index(now)
        if self._last is not None and self._last.seq == idx:
            return self._last          # one sample per seq, as a monitor converts at its rate
        s = self.settings
        frac = w.battery_fraction
        if w.fault_active("battery-low", now):
            frac = min(frac, 0.05)
        ocv = s.empty_v + (s.full_v - s.empty_v) * frac
        current = w.power_w / max(ocv, 1.0)
        self._last = BatterySample(self._t(idx), idx, ocv - s.internal_ohm * current, frac, current)
        return self._last
