"""The simulated user's voice (hal/sim/speech.py): scripted phrases spoken by espeak-ng into a
noisy microphone stream and decoded by the robot's own recogniser, with the sim-time model of
when a result is ready; and, through the whole app, "stop" -> zero speed on the first tick
after recognition, with the report's speech block and the order of what the user is told."""
from __future__ import annotations

import pytest

from hal.board import BuildContext
from hal.errors import ConfigError
from hal.sim.devices import SimClock, SimClockSettings
from hal.sim.speech import SimSpeechIn, SimSpeechInSettings
from hal.sim.scenario import parse_fault_arg
from robotapp.interaction.commands import grammar_phrases
from robotapp.simrun import SimOptions, SimRun
from tests.interaction.conftest import require

TICK_NS = 33_333_333

ROOM = {
    "name": "speech-room", "seed": 0, "duration_s": 8.0,
    "robot": {"start": [0.0, 0.0]},
    "user": {"speed_schedule": [[0, 0.8]]},
    "floor": {"texture": "tiles"},
    "ceiling": {"height_m": 3.0},
    "walls": [{"name": "hall", "points": [[-3.0, -6.0], [30.0, -6.0], [30.0, 6.0], [-3.0, 6.0]],
               "closed": True, "texture": "posters"}],
}


@pytest.fixture
def voice():
    require("espeak-ng")
    pytest.importorskip("pocketsphinx")


@pytest.fixture
def speech_device(scenario_file):
    opened = []

    def make(speech, **settings):
        ctx = BuildContext("test", options={"scenario": scenario_file({**ROOM, "speech": speech})})
        ctx.clock = SimClock(SimClockSettings(), ctx)
        dev = SimSpeechIn(SimSpeechInSettings(**settings), ctx)
        dev.set_phrases(grammar_phrases())
        opened.append(dev)
        return dev, ctx.clock, ctx.clock.world
    yield make
    for dev in opened:
        dev.close()


def run_for(dev, clock, seconds):
    utts = []
    for _ in range(int(seconds * 1e9 / TICK_NS)):
        clock.advance_ns(TICK_NS)
        utts += dev.poll()
    return utts


@pytest.mark.parametrize("cpu_scale", [1.0, 8.0])
def test_a_phrase_is_decoded_and_ready_at_its_modelled_time(voice, speech_device, cpu_scale):
    dev, clock, world = speech_device([{"at_s": 1.0, "text": "stop"}], decode_cpu_scale=cpu_scale)
    utts = run_for(dev, clock, 8.0)
    assert [u.text for u in utts] == ["stop"]
    (phrase,) = dev.phrase_log()["phrases"]
    assert phrase["start_s"] == 1.0 and phrase["end_s"] > 1.2          # the voice takes time to say it
    (h,) = phrase["heard"]
    # the endpointer's end is near the true end; its decision comes after it (its window)
    assert phrase["end_s"] - 0.15 <= h["speech_end_s"] <= phrase["end_s"] + 0.4
    assert h["decided_s"] > h["speech_end_s"]
    assert abs(utts[0].t_ns - world.t0_ns - h["speech_end_s"] * 1e9) <= 0.5e5     # the log rounds to 0.1 ms
    # ready when the decode's CPU time (scaled) has passed in sim time; polled at the next tick
    assert h["decode_cpu_ms"] > 0
    assert h["recognised_s"] == pytest.approx(h["decided_s"] + h["decode_cpu_ms"] * cpu_scale / 1000, abs=2e-4)
    assert h["recognised_s"] - 1e-4 <= h["polled_s"] < h["recognised_s"] + TICK_NS / 1e9


def test_background_noise_alone_is_not_speech(voice, speech_device):
    dev, clock, _ = speech_device([{"at_s": 5.5, "text": "go"}])     # nothing said before 5.5 s
    assert run_for(dev, clock, 5.0) == []
    assert dev.phrase_log()["unmatched"] == []


def test_the_user_repeats_when_the_robot_asks(voice, speech_device):
    dev, clock, world = speech_device([{"at_s": 0.5, "text": "battery"}], repeats=1, repeat_delay_s=1.5)
    run_for(dev, clock, 2.5)
    t_ask = clock.now_ns()
    world.spoken.append((t_ask, "sorry, say that again", 1))          # what SimSpeechOut records
    run_for(dev, clock, 4.0)
    first, again = dev.phrase_log()["phrases"]
    assert (again["text"], again["repeat"], again["first_start_s"]) == ("battery", 1, first["start_s"])
    assert again["start_s"] == pytest.approx((t_ask - world.t0_ns) / 1e9 + 1.5, abs=1e-3)
    assert again["end_s"] - again["start_s"] > first["end_s"] - first["start_s"]    # said more slowly
    assert again["heard"], "the repeat was not decoded"
    world.spoken.append((clock.now_ns(), "sorry, say that again", 1))  # at most `repeats` times
    run_for(dev, clock, 3.0)
    assert len(dev.phrase_log()["phrases"]) == 2


# a recogniser that dies: tests/interaction/test_decoder_process.py (the sim's child included)


def test_a_voice_espeak_does_not_have_is_a_config_error(voice, speech_device):
    with pytest.raises(ConfigError, match="cannot synthesise 'go' with voice 'xx-nonexistent'"):
        speech_device([{"at_s": 0.5, "text": "go"}], voice="xx-nonexistent")


def test_the_text_path_records_phrases_too(speech_device):
    dev, clock, _ = speech_device([{"at_s": 0.5, "text": "go"}], recognise=False)
    utts = run_for(dev, clock, 2.0)
    assert [u.text for u in utts] == ["go"]
    log = dev.phrase_log()
    assert log["path"] == "text" and log["phrases"][0]["heard"][0]["text"] == "go"


# ---------------------------------------------------------------- the whole app

STOP_AT_S = 3.5
FAULT = "asr-crash@4.8:0.5"     # the recogniser dies after the stop: told and felt, in order


def assert_told_in_order(events):
    """Every announced stop and turn, and every fault, has its spoken message and its
    haptic pattern in the events: the pattern at the announcement, the message at it or
    after it (the speaker may be busy) but before a turn begins."""
    for i, e in enumerate(events):
        if e["kind"] == "announce" and e["what"] == "stop":
            want_text, pattern, until = f"stopping, {e['reason']}", "stop", e["t_s"] + 0.5
        elif e["kind"] == "announce" and e["what"].startswith("turn"):
            want_text, pattern = f"turning {e['what'].split()[1]}", "turn"
            until = e["t_s"] + e["lead_ms"] / 1000
        elif e["kind"] == "safety" and e["verdict"] == "fault":
            want_text, pattern, until = "", "fault", e["t_s"] + 0.5
        else:
            continue
        same_tick = [x for x in events if x["t_s"] == e["t_s"] and x.get("source") != "sim"]
        assert any(x["kind"] == "haptic" and x["pattern"] == pattern for x in same_tick), (e, same_tick)
        later = [x for x in events[i:] if x["kind"] == "say" and x["t_s"] <= until]
        assert any(x["text"].startswith(want_text) and (want_text or x["priority"] == 2) for x in later), (e, later)


def test_stop_gives_zero_speed_on_the_first_tick_after_recognition(voice, tmp_path, scenario_file):
    scene = {**ROOM, "speech": [{"at_s": 0.5, "text": "go"}, {"at_s": STOP_AT_S, "text": "stop"}]}
    run = SimRun(SimOptions(scenario=scenario_file(scene), duration_s=6.0, speech="recogniser",
                            out_dir=str(tmp_path / "out"), progress=False, faults=(parse_fault_arg(FAULT),)))
    report = run.run()
    speech = report["speech"]
    assert speech["path"] == "recogniser" and speech["phrases_scripted"] == 2
    (stop,) = [p for p in speech["phrases"] if p["expected"] == "stop" and p["command"] == "stop"]
    assert stop["wheel_rps_before"] is not None and min(stop["wheel_rps_before"]) > 0, "the robot was not moving"
    tick_s = 1 / report["loop"]["rate_hz"]
    # handled by the first tick at or after the result was ready, and that tick commanded zero
    assert stop["recognised_s"] - 1e-4 <= stop["handled_s"] < stop["recognised_s"] + tick_s
    assert stop["ticks_late"] == 0 and stop["zero_speed_s"] == stop["handled_s"]
    assert stop["end_to_zero_ms"] == stop["end_to_command_ms"] > 0
    assert speech["end_to_command_ms_max"] >= stop["end_to_command_ms"]
    # the events tell the same story, in order: said, heard, commanded, felt, announced, spoken
    ev = report["events"]
    kinds = [(e["kind"], e.get("text") or e.get("name") or e.get("pattern") or e.get("what"))
             for e in ev if e["t_s"] == stop["handled_s"] and e["kind"] in ("heard", "command", "haptic", "say",
                                                                          "announce")]
    assert kinds[:5] == [("heard", "stop"), ("command", "stop"), ("haptic", "stop"), ("announce", "stop"),
                         ("say", "stopping, you said stop")], kinds
    said = next(e for e in ev if e["kind"] == "user-says" and e["text"] == "stop")
    assert said["start_s"] == STOP_AT_S and said["t_s"] == stop["end_s"] < stop["handled_s"]
    (fault,) = report["faults"]
    assert fault["kind"] == "asr-crash" and fault["detected_s"] is not None
    assert any(e["kind"] == "safety" and e["verdict"] == "fault" for e in ev)
    assert_told_in_order(ev)


def test_a_stop_ready_just_after_a_tick_is_not_counted_late_by_the_report():
    """recognised_s is rounded to 0.1 ms: a result ready 0.04 ms after a tick must not count
    that tick (which could not have heard it) as a tick late. (It did, once in CI.)"""
    from robotapp.simrun import speech_report
    t0 = 1_000_000_000
    ticks = [t0 + k * TICK_NS for k in range(120)]
    ready_ns = ticks[100] + 40_000                       # between ticks 100 and 101
    drive = [(t, (0.0, 0.0) if t >= ticks[101] else (2.0, 2.0)) for t in ticks]
    s = lambda ns: round((ns - t0) / 1e9, 4)            # noqa: E731  (as the sim's records)
    log = {"path": "recogniser", "unmatched": [], "phrases": [{
        "text": "stop", "repeat": 0, "start_s": 2.9, "first_start_s": 2.9, "end_s": 3.2,
        "heard": [{"text": "stop", "confidence": 0.9, "recognised_s": s(ready_ns), "polled_s": s(ticks[101])}]}]}
    events = [{"t_s": s(ticks[101]), "kind": "heard", "text": "stop", "command": "stop"}]
    (stop,) = speech_report(log, events, drive, t0)["phrases"]
    assert stop["handled_s"] == s(ticks[101]) and stop["zero_speed_s"] == stop["handled_s"]
    assert stop["ticks_late"] == 0 and stop["wheel_rps_before"] == [2.0, 2.0]
    # a robot that goes on driving for a tick after hearing it is late by one
    late = [(t, (0.0, 0.0) if t >= ticks[102] else (2.0, 2.0)) for t in ticks]
    (stop,) = speech_report(log, events, late, t0)["phrases"]
    assert stop["ticks_late"] == 1 and stop["zero_speed_s"] == s(ticks[102])


def test_the_sim_board_hears_the_user_through_the_recogniser(voice, tmp_path):
    """boards/sim.toml's default (what scripts/sim runs): doorway's "go" is spoken and decoded,
    asked for again if the recogniser rejects it, and the robot guides on the command it heard."""
    r = SimRun(SimOptions(scenario="doorway", duration_s=8.0, out_dir=str(tmp_path), progress=False)).run()
    speech = r["speech"]
    assert speech["path"] == "recogniser"
    assert speech["recognised_with_repeats"] == speech["phrases_scripted"] == 1      # the first time or again
    heard = [p for p in speech["phrases"] if p["command"] == "go"]
    assert len(heard) == 1
    kinds = [(e["kind"], e.get("name") or e.get("mode")) for e in r["events"]]
    i = kinds.index(("command", "go"))
    assert ("mode", "guiding") in kinds[i:]
    t_go = r["events"][i]["t_s"]
    assert t_go == pytest.approx(heard[0]["handled_s"], abs=1e-3)
    if heard[0]["repeat"]:       # a rejection was answered before the user said it again
        said = [e["text"] for e in r["events"] if e["kind"] == "say" and e["t_s"] < heard[0]["start_s"]]
        assert any("say that again" in t for t in said)
    assert r["outcome"]["distance_m"] > 0.3
