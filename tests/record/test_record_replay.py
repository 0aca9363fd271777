"""Record a walk on the mock board, replay it with --check: identical, or the difference is found."""
from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from hal.replay import format as fmt
from hal.replay.reader import load
from robotapp.cli import main


def test_replay_check_of_an_eventful_walk_is_identical(recorded_walk, capsys):
    path, app, hal = recorded_walk
    said = hal.speech_out.texts()
    assert "gyro" in " ".join(said) and len(said) >= 4      # the walk did say things
    capsys.readouterr()
    assert main(["replay", str(path), "--check"]) == 0
    out = capsys.readouterr().out
    assert "check: identical" in out and "180 of 180 recorded ticks" in out


def test_recorded_outputs_are_what_the_devices_were_given(recorded_walk):
    path, app, hal = recorded_walk
    rec = load(path)
    assert rec.clean and rec.complete and rec.dropped == 0
    drive = [p for t, _, p in rec.outputs() if t == fmt.DRIVE_TOPIC]
    # every call (the mock keeps only those that worked), the final safe stop too
    assert len([p for p in drive if "error" not in p]) == len(hal.drive.commands)
    assert drive[-1] == {"action": "stop"}
    spoken = [p["text"] for t, _, p in rec.outputs() if t == fmt.SPEECH_OUT_TOPIC and p["action"] == "say"]
    assert spoken == hal.speech_out.texts()
    errors = [s for s in rec.states("gyro").states if s["state"] == "error"]
    assert errors and errors[0]["error"]["type"] == "DeviceDisconnected"
    failed = [p for p in drive if "error" in p]                # a command the drive refused
    assert failed and failed[0]["error"] == {"type": "DeviceTimeout", "device": "drive", "message": "no status packet"}
    assert any(p["action"] == "set_wheel_velocities" and p["left_rps"] > 0 for p in drive)   # it moved


def test_replay_check_fails_when_the_app_behaves_differently(recorded_walk, capsys, monkeypatch):
    path, _, _ = recorded_walk
    from robotapp.interaction import core
    orig = core.Interaction.say

    def say(self, text, *a, **kw):      # a changed message: the check must see it
        return orig(self, text.replace("gyro", "gyroscope"), *a, **kw)

    monkeypatch.setattr(core.Interaction, "say", say)
    capsys.readouterr()
    assert main(["replay", str(path), "--check"]) == 1
    err = capsys.readouterr().err
    assert "check: FAILED" in err and "gyroscope" in err


def test_replayed_frames_are_bit_identical_to_the_ones_seen(recorded_walk):
    path, app, hal = recorded_walk
    from robotapp.commands.replay import build_replay
    rapp, rhal, n = build_replay(str(path), load(path))
    assert n == 180
    seen = {}
    rapp.after_tick.append(lambda robot: seen.setdefault(robot.last_snapshot.frame.seq,
                                                         robot.last_snapshot.frame.gray))
    rapp.run(40, close_hal=False)
    assert len(seen) >= 30
    for seq, gray in seen.items():
        assert np.array_equal(gray, app.frames_seen[seq]), f"frame {seq} differs"
    rhal.close()


def _no_constants(name):
    raise AssertionError(f"{name} is not JSON")


def _check_against_schema(value, schema, where):
    """A small JSON-schema check (types, properties, items, enum) for the subset we write."""
    types = schema.get("type")
    if types is not None:
        names = types if isinstance(types, list) else [types]
        ok = {"object": isinstance(value, dict), "array": isinstance(value, list),
              "string": isinstance(value, str), "boolean": isinstance(value, bool),
              "integer": isinstance(value, int) and not isinstance(value, bool),
              "number": isinstance(value, (int, float)) and not isinstance(value, bool),
              "null": value is None}
        assert any(ok[n] for n in names), f"{where}: {value!r} is not {names}"
    if "enum" in schema and value is not None:
        assert value in schema["enum"], f"{where}: {value!r} not in {schema['enum']}"
    if "oneOf" in schema:
        assert any(value == alt.get("const") for alt in schema["oneOf"]), where
    if isinstance(value, dict) and "properties" in schema:
        props = schema["properties"]
        if not schema.get("additionalProperties"):
            assert set(value) <= set(props), f"{where}: unknown fields {set(value) - set(props)}"
        for k, v in value.items():
            if k in props:
                _check_against_schema(v, props[k], f"{where}.{k}")
    if isinstance(value, list) and "items" in schema:
        for i, v in enumerate(value):
            _check_against_schema(v, schema["items"], f"{where}[{i}]")


def test_every_message_matches_its_channel_schema_and_opens_with_the_summary(recorded_walk):
    path, _, _ = recorded_walk
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()                      # a finished file has its index
        assert summary.statistics.message_count > 1000
        names = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
        assert names["/camera/image"] == "foxglove.CompressedImage"
        assert names[fmt.EVENTS_TOPIC] == "foxglove.Log"
        for topic in (fmt.FLOW_TOPIC, fmt.HISTOGRAM_TOPIC, fmt.DRIVE_TOPIC, fmt.SPEECH_OUT_TOPIC, fmt.DECISION_TOPIC, "/gyro", "/cane",
                      "/drive/encoders", fmt.SPEECH_IN_TOPIC, fmt.HAPTIC_TOPIC):
            assert topic in names
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
            # strict JSON (no NaN: Foxglove would reject the message), and as its schema says
            value = json.loads(message.data, parse_constant=_no_constants)
            _check_against_schema(value, json.loads(schema.data), channel.topic)


def test_schema_checker_catches_a_wrong_message():
    from robotapp.record.schemas import DRIVE_COMMAND
    try:
        _check_against_schema({"action": "stop", "v_mps": "fast"}, DRIVE_COMMAND, "m")
    except AssertionError:
        return
    raise AssertionError("the schema check accepted a string speed")


def _sim_landed() -> bool:
    import importlib.util
    return importlib.util.find_spec("hal.sim.devices") is not None


@pytest.mark.skipif(not _sim_landed(), reason="the sim backend has not landed")
def test_a_sim_run_replays_identically(tmp_path, capsys):
    from hal.board import build_hal
    from robotapp.app import App
    from robotapp.config import load_board
    from robotapp.record import attach

    config = load_board("sim")
    hal = build_hal(config.devices, config.path)
    app = App(hal, config)
    attach(app, tmp_path / "sim.mcap")
    app.run(60)
    capsys.readouterr()
    assert main(["replay", str(tmp_path / "sim.mcap"), "--check"]) == 0
    assert "check: identical" in capsys.readouterr().out
