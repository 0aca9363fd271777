"""Fault by fault (issue 10): the robot detects it within its bound, commands zero speed
within 100 ms of detection, tells the user by voice and vibration, does not crash, and
guides again after the fault clears (after the user's "go" for a latched fault).

The bounds here are the ones the README's Safety table states.
"""
from __future__ import annotations

import pytest

from hal.sim.scenario import parse_fault_arg
from robotapp.simrun import SimOptions, SimRun

INJECT_S = 2.5
DURATION_S = 1.0
GO_AGAIN_S = 4.2
RUN_S = 5.6

# kind: (detection bound after injection in s, latched until "go", the user's speaker works)
FAULTS = {
    "camera-freeze": (0.35, True, True),
    "camera-stall": (0.30, True, True),
    "camera-disconnect": (0.10, True, True),
    "camera-garbage": (0.10, True, True),
    "encoder-stuck": (0.60, True, True),
    "encoder-glitch": (0.20, True, True),
    "drive-disconnect": (0.10, True, True),
    "gyro-stuck": (0.40, True, True),
    "gyro-noise": (0.60, True, True),
    "gyro-disconnect": (0.10, True, True),
    "grip-release": (0.60, False, True),
    "cane-disconnect": (0.10, True, True),
    "battery-low": (0.60, False, True),
    "loop-stall": (0.70, True, True),
    "i2c-error": (0.10, True, True),
    "serial-garbage": (0.10, True, True),
    "servo-timeout": (0.10, True, True),
    "heartbeat-loss": (0.10, True, True),
    "asr-crash": (0.10, True, True),
    "tts-fail": (1.20, True, False),     # from injection: detected at the next message, said by the user
}

HALL = {
    "name": "open-hall", "seed": 0, "duration_s": RUN_S,
    "robot": {"start": [0.0, 0.0]},
    "user": {"speed_schedule": [[0, 0.8]]},
    "floor": {"texture": "tiles"},
    "ceiling": {"height_m": 3.0},
    "walls": [{"name": "hall", "points": [[-3.0, -6.0], [30.0, -6.0], [30.0, 6.0], [-3.0, 6.0]],
               "closed": True, "texture": "posters"}],
    "speech": [{"at_s": 0.5, "text": "go"}, {"at_s": GO_AGAIN_S, "text": "go"}],
}


def _events_after(report, t_s, kind):
    return [e for e in report["events"] if e["kind"] == kind and e["t_s"] >= t_s - 1e-4]


@pytest.mark.parametrize("kind", sorted(FAULTS))
def test_fault_is_detected_stopped_told_and_recovered(kind, tmp_path, scenario_file):
    bound_s, latched, speaker_ok = FAULTS[kind]
    hall = dict(HALL)
    duration_s = DURATION_S
    if kind == "tts-fail":    # the user asks for something while the speaker is broken
        hall["speech"] = HALL["speech"] + [{"at_s": INJECT_S + 0.1, "text": "battery"}]
        duration_s = 1.8      # the simulated user waits for silence before speaking
    run = SimRun(SimOptions(scenario=scenario_file(hall), duration_s=RUN_S, out_dir=str(tmp_path),
                            progress=False, speech="text", faults=(parse_fault_arg(f"{kind}@{INJECT_S}:{duration_s}"),)))
    report = run.run()                      # nothing crashed: the run came back with its report
    (fault,) = report["faults"]
    assert fault["detected_s"] is not None, f"{kind} not detected"
    assert fault["detected_s"] - INJECT_S <= bound_s + 1e-3
    assert fault["stopped_s"] is not None and fault["stopped_s"] - fault["detected_s"] <= 0.100 + 1e-3
    detected = fault["detected_s"]
    safety_says = [e for e in _events_after(report, detected, "say") if e["priority"] == 2]
    felt = [e for e in _events_after(report, detected, "haptic") if e["pattern"] in ("fault", "stop")]
    assert felt, f"{kind}: no stop or fault pattern"
    if speaker_ok:
        assert safety_says and safety_says[0]["t_s"] - detected <= 0.2, f"{kind}: not told in time"
    else:                                   # said once the speaker works again
        assert any(e["t_s"] >= INJECT_S + duration_s for e in safety_says), f"{kind}: never told"
    world = run.hal.extras["world"]
    if kind != "i2c-error":                 # the haptic driver is on the failed I2C bus
        t_det_ns = world.t0_ns + int((detected - 1e-4) * 1e9)     # event times are rounded to 0.1 ms
        assert any(t >= t_det_ns and level >= 0.8 for t, level in world.haptic_levels), f"{kind}: motor never buzzed"
    # guiding again after the fault has cleared (and, for a latched fault, the user said go)
    resume_after = GO_AGAIN_S if latched else INJECT_S + duration_s
    modes = [e["mode"] for e in _events_after(report, resume_after, "mode")]
    assert "guiding" in modes, f"{kind}: did not resume ({modes})"
    if latched:    # and not before the user said go
        early = [e for e in report["events"] if e["kind"] == "mode" and detected < e["t_s"] < GO_AGAIN_S]
        assert all(e["mode"] != "guiding" for e in early), f"{kind}: resumed without go"


def test_wheel_slip_is_detected_announced_and_slows(tmp_path, scenario_file):
    """Seed 003 against the wheels: a slip (the ground moving at half the wheel speed) is seen
    within 0.5 s, said, and the speed is capped while it lasts; it needs no "go" to clear."""
    run = SimRun(SimOptions(scenario=scenario_file(HALL), duration_s=RUN_S, out_dir=str(tmp_path),
                            progress=False, speech="text", faults=(parse_fault_arg(f"slip@{INJECT_S}:{DURATION_S}"),)))
    report = run.run()
    (fault,) = report["faults"]
    assert fault["detected_s"] is not None and fault["detected_s"] - INJECT_S <= 0.5 + 1e-3
    safety = [e for e in report["events"] if e["kind"] == "safety" and "slip" in e["causes"]]
    assert safety[0]["verdict"] == "slow"
    assert any("slipping" in e["text"] for e in _events_after(report, fault["detected_s"], "say"))
    cap = run.app.config.safety.slow_speed_mps
    world = run.hal.extras["world"]
    t_det = world.t0_ns + int((fault["detected_s"] - 1e-4) * 1e9)
    t_end = world.t0_ns + int((INJECT_S + DURATION_S) * 1e9)
    r = run.app.config.settings("drive").wheel_radius_m
    during = [r * (left + right) / 2 for t, (left, right) in run.hal.drive.commands if t_det < t < t_end]
    assert during and max(during) <= cap + 1e-6
    assert not any(e["t_s"] > INJECT_S + DURATION_S + 0.5 and "slip" in e["causes"]
                   for e in report["events"] if e["kind"] == "safety")
