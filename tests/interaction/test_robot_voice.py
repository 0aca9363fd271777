"""Voice commands through the whole app on the mock board (scripted phrases as text)."""
from __future__ import annotations

from hal.board import build_hal
from robotapp.app import App
from robotapp.config import load_board

MS = 1_000_000


def make_app():
    config = load_board("mock")
    hal = build_hal(config.devices, config.path)
    return App(hal, config), hal


def _said(hal, text):
    return [t for t, (s, _p) in hal.speech_out.spoken if text in s]


def test_stop_zero_speed_first_tick_then_why_and_battery():
    app, hal = make_app()
    t0 = hal.clock.now_ns()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.speech_in.say(t0 + 2000 * MS, "stop")
    hal.speech_in.say(t0 + 3000 * MS, "why did we stop")
    hal.speech_in.say(t0 + 8000 * MS, "battery")
    app.run(900, close_hal=False)
    heard = [e for e in app.robot.events if e["kind"] == "command" and e["name"] == "stop"]
    assert heard
    stop_cmds = [(t, c) for t, c in hal.drive.commands if t >= t0 + 2000 * MS]
    assert stop_cmds[0][1] == (0.0, 0.0)                 # zero on the first tick after hearing it
    assert _said(hal, "stopping, you said stop")
    assert _said(hal, "we stopped because you said stop")
    assert _said(hal, "battery 90 percent")
    kinds = [e.get("pattern") for e in app.robot.events if e["kind"] == "haptic"]
    assert "stop" in kinds
    hal.close()


def test_where_am_i_louder_and_rejection():
    app, hal = make_app()
    t0 = hal.clock.now_ns()
    hal.gps.fix = (51.5, -0.12)
    hal.speech_in.say(t0 + 500 * MS, "where am i")
    hal.speech_in.say(t0 + 3000 * MS, "louder")
    hal.speech_in.say(t0 + 5000 * MS, "stop the music")            # not a whole phrase
    hal.speech_in.say(t0 + 7000 * MS, "go", confidence=0.1)        # too unsure
    app.run(900, close_hal=False)
    where = [s for _, (s, _p) in hal.speech_out.spoken if s.startswith("walked")]
    assert where and "GPS 51.5000 north, 0.1200 west" in where[0]
    assert _said(hal, "volume 95 percent")
    assert app.robot.interaction.volume == 0.95
    sorry = [e for e in app.robot.events if e["kind"] == "heard" and e["command"] is None]
    assert len(sorry) == 2                                           # both rejected ...
    assert len(_said(hal, "sorry, say that again")) == 1             # ... the second within 5 s quietly
    assert not [e for e in app.robot.events if e["kind"] == "command" and e["name"] in ("stop", "go")]
    hal.close()


def test_stale_camera_fault_has_fault_pattern_and_message_in_order():
    app, hal = make_app()
    t0 = hal.clock.now_ns()
    hal.speech_in.say(t0 + 100 * MS, "go")
    hal.camera.hold(t0 + 2000 * MS, t0 + 4000 * MS)
    app.run(200, close_hal=False)
    ev = [e for e in app.robot.events if e["kind"] in ("say", "haptic", "safety")]
    i_safety = next(i for i, e in enumerate(ev) if e["kind"] == "safety" and "camera-stale" in e["causes"])
    after = ev[i_safety:]
    assert any(e["kind"] == "haptic" and e["pattern"] == "fault" for e in after)
    assert any(e["kind"] == "say" and "camera" in e["text"] for e in after)
    hal.close()
