"""The interaction layer on the mock board: queue, priorities, repeats, announcements, haptics."""
from __future__ import annotations

import pytest

from hal.board import build_hal
from hal.interfaces import PRIORITY_INFO, PRIORITY_NAVIGATION, PRIORITY_SAFETY, EncoderSample, Utterance
from robotapp.config import load_board, replace_section
from robotapp.interaction.core import Interaction, Odometry

MS = 1_000_000


class Rig:
    def __init__(self, **changes):
        config = load_board("mock")
        if changes:
            config = replace_section(config, "interaction", **changes)
        self.hal = build_hal(config.devices, config.path)
        self.events = []
        self.ia = Interaction(self.hal, config, lambda kind, **f: self.events.append((kind, f)))
        self.t = self.hal.clock.now_ns()

    def spoken(self):
        return self.hal.speech_out.texts()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.hal.close()


def step(rig, ms, step_ms=33):
    end = rig.t + ms * MS
    while rig.t < end:
        rig.t += step_ms * MS
        rig.hal.clock.sleep_until_ns(rig.t)
        rig.ia.step(rig.t)


def test_no_two_messages_at_once_and_priority_order(rig):
    ia = rig.ia
    ia.say("information one", PRIORITY_INFO, rig.t)
    ia.say("navigation one", PRIORITY_NAVIGATION, rig.t)
    step(rig, 40)
    assert rig.spoken() == ["navigation one"]          # the more urgent goes first
    step(rig, 100)
    assert rig.spoken() == ["navigation one"]          # the other waits while it plays
    step(rig, 3000)
    assert rig.spoken() == ["navigation one", "information one"]


def test_safety_cuts_off_information(rig):
    ia = rig.ia
    ia.say("a long information message about the weather today", PRIORITY_INFO, rig.t)
    step(rig, 40)
    ia.say("stopping, handle released", PRIORITY_SAFETY, rig.t)
    step(rig, 40)
    assert rig.spoken()[-1] == "stopping, handle released"
    assert any(kind == "say-cut" for kind, _ in rig.events)


def test_same_message_not_repeated_within_interval(rig):
    ia = rig.ia
    assert ia.say("battery low", PRIORITY_NAVIGATION, rig.t, key="battery-low")
    step(rig, 2000)
    assert not ia.say("battery low", PRIORITY_NAVIGATION, rig.t, key="battery-low")
    step(rig, 2500)                                      # 4.5 s > repeat_interval_s (4 s)
    assert ia.say("battery low", PRIORITY_NAVIGATION, rig.t, key="battery-low")
    step(rig, 1000)
    assert rig.spoken().count("battery low") == 2


def test_repeat_says_the_last_message_again(rig):
    rig.ia.say("turning left", PRIORITY_NAVIGATION, rig.t)
    step(rig, 2000)
    rig.ia.repeat_last(rig.t)
    step(rig, 2000)
    assert rig.spoken() == ["turning left", "turning left"]
    assert rig.ia.last_message == "turning left"


def test_sorry_is_rate_limited(rig):
    for i in range(10):                                  # ten rejected utterances in 3 s
        rig.ia.hear([Utterance(rig.t, i, "what time is it", 0.2)], rig.t)
        step(rig, 300)
    assert rig.spoken().count("sorry, say that again") == 1
    step(rig, 3000)
    rig.ia.hear([Utterance(rig.t, 99, "", 0.0)], rig.t)
    step(rig, 1500)
    assert rig.spoken().count("sorry, say that again") == 2


def test_low_confidence_is_rejected_high_accepted(rig):
    assert rig.ia.hear([Utterance(rig.t, 1, "stop", 0.1)], rig.t) == []
    cmds = rig.ia.hear([Utterance(rig.t, 2, "stop", 0.95)], rig.t)
    assert [c.name for c in cmds] == ["stop"]
    # between the two thresholds: a stop counts, a go does not (a false stop is safe)
    mid = (rig.ia.config.stop_min_confidence + rig.ia.config.min_confidence) / 2
    assert [c.name for c in rig.ia.hear([Utterance(rig.t, 3, "stop", mid)], rig.t)] == ["stop"]
    assert rig.ia.hear([Utterance(rig.t, 4, "go", mid)], rig.t) == []


def test_turn_announced_ahead_with_double_pulse(rig):
    at = rig.t + rig.ia.lead_ns()
    assert rig.ia.lead_ns() >= 500 * MS
    lead = rig.ia.announce_turn("left", at, rig.t)
    assert lead >= 500 * MS
    step(rig, 40)
    said_at = rig.hal.speech_out.spoken.last()[0]
    assert rig.hal.speech_out.texts() == ["turning left"]
    assert at - said_at >= 500 * MS
    assert ("haptic", {"pattern": "turn"}) in rig.events
    step(rig, 600, step_ms=10)
    levels = [lvl for _, lvl in rig.hal.haptic.levels]
    rises = sum(1 for a, b in zip([0.0] + levels, levels) if a == 0 and b > 0)
    assert rises == 2                                      # the double pulse reached the motor


def test_announcement_dropped_once_its_turn_has_begun(rig):
    rig.ia.say("a long information message about many things at once", PRIORITY_INFO, rig.t)
    step(rig, 40)
    rig.ia.say("stopping soon", PRIORITY_SAFETY, rig.t + 0)  # occupies the speaker at safety level
    step(rig, 40)
    at = rig.t + 600 * MS
    rig.ia.announce_turn("right", at, rig.t)
    step(rig, 2000)
    assert "turning right" not in rig.spoken()              # never said during or after the turn
    assert any(kind == "announce-dropped" for kind, _ in rig.events)


def test_late_turn_is_not_announced(rig):
    assert rig.ia.announce_turn("left", rig.t - 1, rig.t) < 0
    step(rig, 100)
    assert rig.spoken() == []


def _pulse_starts(rig, ms):
    levels = rig.hal.haptic.levels
    before = len(levels)
    step(rig, ms, step_ms=10)
    return sum(1 for _, lvl in list(levels)[before:] if lvl > 0)


def test_proximity_pulses_faster_as_the_obstacle_nears(rig):
    rig.ia.set_proximity(2.2)
    far = _pulse_starts(rig, 3000)
    rig.ia.set_proximity(0.6)
    near = _pulse_starts(rig, 3000)
    rig.ia.set_proximity(None)
    none = _pulse_starts(rig, 3000)
    assert far >= 1 and near > 2 * far and none == 0
    assert rig.ia.pulse_rate_hz() == 0.0


def test_stop_and_fault_patterns_differ():
    from robotapp.interaction.patterns import PATTERNS
    stop, turn, fault = PATTERNS["stop"], PATTERNS["turn"], PATTERNS["fault"]
    assert max(d for lvl, d in stop.steps if lvl > 0) >= 500 * MS          # a long buzz
    assert sum(1 for lvl, _ in turn.steps if lvl > 0) == 2                  # a double pulse
    assert sum(1 for lvl, _ in fault.steps if lvl > 0) >= 4                 # unlike both
    assert len({stop.steps, turn.steps, fault.steps}) == 3


def test_volume_changes_reach_a_backend_that_can(rig):
    got = []
    rig.hal.speech_out.set_volume = got.append             # a backend with set_volume
    v0 = rig.ia.volume
    rig.ia.change_volume(True, rig.t)
    rig.ia.change_volume(False, rig.t)
    rig.ia.change_volume(False, rig.t)
    assert got == pytest.approx([min(1.0, v0 + 0.15), v0, v0 - 0.15])
    for _ in range(20):
        rig.ia.change_volume(False, rig.t)
    assert rig.ia.volume == pytest.approx(rig.ia.config.min_volume)   # alarms stay audible


def test_odometry_distance_and_heading():
    odo = Odometry(wheel_radius_m=0.05, track_width_m=0.30)
    # 2 m straight, then turn on the spot 90 degrees left (right wheel forward, left back)
    rad_2m = 2.0 / 0.05
    quarter = (0.30 / 2) * (3.141592653589793 / 2) / 0.05
    samples = [(0, 0.0, 0.0), (1, rad_2m, rad_2m), (2, rad_2m - quarter, rad_2m + quarter)]
    for seq, l, r in samples:
        odo.update(EncoderSample(seq, seq, l, r, 0.0, 0.0))
    assert odo.x_m == pytest.approx(2.0)
    assert odo.heading_rad == pytest.approx(3.141592653589793 / 2)
    assert "turned 90 degrees left" in odo.describe()
    assert "2.0 metres" in odo.describe()


def test_a_pattern_asked_for_every_tick_is_one_buzz_not_a_constant_one(rig):
    """A state that lasts (boxed in, waiting) may ask for its pattern on every tick: the
    motor must still go quiet between buzzes, and the events say it once."""
    for _ in range(60):                                   # 2 s of ticks, each asking again
        rig.ia.vibrate("stop", rig.t)
        step(rig, 33)
    levels = rig.hal.haptic.levels.values()
    assert levels[0] > 0 and 0.0 in levels                # buzzed, then went quiet
    assert [f["pattern"] for k, f in rig.events if k == "haptic"] == ["stop"]
    # a new stop (announce_stop) or a fault is felt again at once
    rig.ia.announce_stop("obstacle ahead", rig.t, rig.t)
    rig.ia.vibrate("fault", rig.t, again=True)
    rig.ia.vibrate("fault", rig.t, again=True)
    assert [f["pattern"] for k, f in rig.events if k == "haptic"] == ["stop", "stop", "fault", "fault"]
    step(rig, 4100)                                        # after the repeat interval it plays again
    assert rig.ia.vibrate("stop", rig.t)
