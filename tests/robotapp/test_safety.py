"""The supervisor on synthetic snapshots: every cause, its verdict, and the latching rules."""
from __future__ import annotations

import numpy as np

from hal.errors import DeviceTimeout
from hal.interfaces import BatterySample, CaneSample, EncoderSample, Frame, GpsFix, GyroSample
from robotapp.safety import MotionState, SafetyConfig, Supervisor, Verdict
from robotapp.snapshot import Snapshot

MS = 1_000_000
T0 = 10_000 * MS
RNG = np.random.default_rng(3)
IMG = RNG.integers(0, 255, (48, 64), dtype=np.uint8)


class World:
    """Consistent healthy samples at 30 Hz ticks; tests spoil one thing at a time."""

    def __init__(self):
        self.t = T0 + 2000 * MS
        self.seq = 0
        self.angle = 0.0
        self.wheel_rps = 0.0
        self.grip = True
        self.sup = Supervisor(SafetyConfig(), T0)

    def snap(self, **over) -> Snapshot:
        self.seq += 1
        self.angle += self.wheel_rps * 0.033
        s = Snapshot(now_ns=self.t)
        img = IMG if over.pop("frozen", False) else np.roll(IMG, self.seq, axis=1)
        s.frame = Frame(self.t - 5 * MS, self.seq, img)
        s.new_frame = True
        s.encoders = EncoderSample(self.t - 2 * MS, self.seq, self.angle, self.angle, self.wheel_rps, self.wheel_rps)
        s.gyro = GyroSample(self.t - 2 * MS, self.seq, float(RNG.normal(0, 0.01)), None, (0.0, 0.0, 9.81))
        s.cane = CaneSample(self.t, self.seq, False, False, self.grip)
        for key, value in over.items():
            setattr(s, key, value)
        return s

    def step(self, motion=MotionState(), **over):
        a = self.sup.assess(self.snap(**over), motion)
        self.t += 33 * MS
        return a


def codes(a):
    return {c.code for c in a.causes}


def test_healthy_is_go():
    w = World()
    a = w.step()
    assert a.verdict == Verdict.GO and a.may_move and a.speed_cap_mps is None


def test_stale_camera_is_a_fault_latched_until_go():
    w = World()
    w.step()
    old = Frame(w.t - 250 * MS, 1, IMG)
    a = w.step(frame=old, new_frame=False)
    assert a.verdict == Verdict.FAULT and "camera-stale" in codes(a) and a.speed_cap_mps == 0.0
    a = w.step()                       # fresh frames again: still held
    assert not a.may_move and a.needs_go and "camera-stale" in codes(a)
    w.sup.user_said_go()
    assert w.step().may_move


def test_fresh_enough_camera_is_not_stale():
    w = World()
    a = w.step(frame=Frame(w.t - 190 * MS, 1, IMG))
    assert "camera-stale" not in codes(a)


def test_device_error_roles():
    w = World()
    assert w.step(errors={"drive": DeviceTimeout("drive", "no status")}).verdict == Verdict.FAULT
    w = World()
    a = w.step(errors={"gps": DeviceTimeout("gps", "silent")})
    assert a.verdict == Verdict.GO and "gps-error" in codes(a)      # degrades only
    w = World()       # a dead speaker or microphone: the robot cannot talk with the user
    assert w.step(errors={"speech_out": DeviceTimeout("speech_out", "x")}).verdict == Verdict.FAULT
    w = World()
    assert w.step(errors={"ground_camera": DeviceTimeout("ground_camera", "x")}).verdict == Verdict.SLOW


def test_grip_release_stops_after_half_a_second_and_resumes_on_grip():
    w = World()
    w.grip = False
    verdicts = [w.step().verdict for _ in range(20)]     # 33 ms ticks
    first_stop = verdicts.index(Verdict.STOP)
    assert 14 <= first_stop <= 16                        # 0.5 s / 33 ms
    w.grip = True
    assert w.step().may_move                            # a stop, not a latched fault


def test_battery_warning_and_critical():
    w = World()
    a = w.step(battery=BatterySample(w.t, 1, 11.0, 0.15))
    assert a.verdict == Verdict.GO and "battery-low" in codes(a)
    a = w.step(battery=BatterySample(w.t, 2, 10.6, 0.05))
    assert a.verdict == Verdict.STOP and "battery-critical" in codes(a)


def test_tilt_and_bump():
    w = World()
    g = GyroSample(w.t, 99, 0.0, None, (0.0, 9.81 * np.sin(0.6), 9.81 * np.cos(0.6)))   # 34 degrees
    assert "tilt" in codes(w.step(gyro=g))
    w = World()
    g = GyroSample(w.t, 99, 0.0, None, (-20.0, 0.0, 9.81))
    assert "bump" in codes(w.step(gyro=g))


def test_wheel_stall():
    w = World()
    w.wheel_rps = 0.0
    motion = MotionState(wheel_cmd_rps=(10.0, 10.0))
    seen = [("wheel-stall" in codes(w.step(motion))) for _ in range(20)]
    assert not seen[0] and seen[-1]


def test_slip_against_ground_speed():
    w = World()
    w.wheel_rps = 16.0                                   # 0.8 m/s on 5 cm wheels
    seen = [codes(w.step(MotionState((16.0, 16.0), ground_speed_mps=0.6))) for _ in range(15)]
    assert "slip" not in seen[0] and "slip" in seen[-1]
    w2 = World()
    w2.wheel_rps = 16.0
    assert all("slip" not in codes(w2.step(MotionState((16.0, 16.0), ground_speed_mps=0.79))) for _ in range(15))


def test_encoder_glitch():
    w = World()
    w.step()
    w.angle += 50.0                                     # 50 rad in one tick
    assert "encoder-glitch" in codes(w.step())


def test_frozen_camera():
    w = World()
    found = [("camera-frozen" in codes(w.step(frozen=True))) for _ in range(8)]
    assert not found[0] and found[-1]
    w = World()                                          # a live image changes: never frozen
    assert not any("camera-frozen" in codes(w.step()) for _ in range(10))


def test_garbage_frame():
    w = World()
    flat = np.full((48, 64), 128, np.uint8)
    assert "camera-garbage" in codes(w.step(frame=Frame(w.t, 7, flat)))


def test_gyro_stuck():
    w = World()
    stuck = {}
    for i in range(40):
        s = w.snap()
        s.encoders = EncoderSample(w.t, s.encoders.seq, -i * 0.3, i * 0.3, -9.0, 9.0)   # turning on the spot
        s.gyro = GyroSample(w.t, s.gyro.seq, 0.123, None, (0.0, 0.0, 9.81))
        a = w.sup.assess(s)
        w.t += 33 * MS
        stuck[i] = "gyro-stuck" in codes(a) or "gyro-disagrees" in codes(a)
    assert not stuck[0] and stuck[39]


def test_overrun_streak():
    w = World()
    for _ in range(5):
        w.sup.note_overrun(True)
    assert "loop-overrun" in codes(w.step())


def test_user_stop_latched_until_go():
    w = World()
    w.sup.emergency_stop()
    assert not w.step().may_move
    assert not w.step().may_move
    w.sup.user_said_go()
    assert w.step().may_move


def test_stale_gps_degrades_only():
    w = World()
    a = w.step(gps=GpsFix(w.t - 5000 * MS, 1, 51.5, -0.1, 10.0, 1.0, 1, 7))
    assert a.verdict == Verdict.GO and "gps-lost" in codes(a)


def test_missing_samples_after_grace_is_a_fault():
    sup = Supervisor(SafetyConfig(), T0)
    early = sup.assess(Snapshot(now_ns=T0 + 100 * MS))
    assert early.verdict == Verdict.STOP and "camera-waiting" in codes(early)
    late = sup.assess(Snapshot(now_ns=T0 + 2000 * MS))
    assert late.verdict == Verdict.FAULT and "camera-stale" in codes(late)


def test_gyro_noise_and_bias_against_the_wheels():
    rng = np.random.default_rng(5)
    for yaw_fn, code in ((lambda: float(rng.normal(0, 0.6)), "gyro-noisy"), (lambda: 1.2, "gyro-disagrees")):
        w = World()
        found = []
        for i in range(40):
            s = w.snap()
            s.gyro = GyroSample(w.t, s.gyro.seq, yaw_fn() + float(rng.normal(0, 1e-3)), None, (0.0, 0.0, 9.81))
            found.append(code in codes(w.sup.assess(s)))
            w.t += 33 * MS
        assert not found[0] and found[-1], code
    w = World()     # a healthy gyro agreeing with the wheels: nothing
    assert not any({"gyro-noisy", "gyro-disagrees"} & codes(w.step()) for _ in range(40))
