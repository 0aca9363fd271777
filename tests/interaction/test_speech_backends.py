"""The Linux speech backends with real espeak-ng and pocketsphinx; aplay and arecord are
replaced by small programs (there is no sound card on CI), so exit codes can be forced."""
from __future__ import annotations

import io
import json
import os
import stat
import wave

import numpy as np
import pytest

from hal.board import BuildContext
from hal.clocks import MonotonicClock
from hal.errors import DeviceError
from hal.interfaces import PRIORITY_INFO, PRIORITY_SAFETY

from tests.interaction.conftest import require  # noqa: E402
from tests.interaction.waiting import wait_until


def _fake_player(tmp_path, exit_code=0, seconds=0.0):
    """An 'aplay' that reads the WAV stream to the end, records its size and exits with exit_code."""
    log = tmp_path / "played.log"
    prog = tmp_path / "fake-aplay"
    prog.write_text(f"#!/bin/sh\nn=$(cat | wc -c)\nsleep {seconds}\necho \"$n $*\" >> {log}\nexit {exit_code}\n")
    prog.chmod(prog.stat().st_mode | stat.S_IEXEC)
    return str(prog), log


def _out(tmp_path, **kw):
    require("espeak-ng")
    from hal.linux.speech.say import EspeakSpeechOut, EspeakSpeechOutSettings
    return EspeakSpeechOut(EspeakSpeechOutSettings(**kw), BuildContext("<test>", clock=MonotonicClock()))


def test_espeak_into_player_with_settings(tmp_path):
    aplay, log = _fake_player(tmp_path)
    out = _out(tmp_path, aplay=aplay, device="plughw:7,0", voice="en-gb", rate_wpm=200, volume=0.5)
    espeak_cmd, aplay_cmd = out.command("hello")
    assert espeak_cmd[:8] == ["espeak-ng", "-v", "en-gb", "-s", "200", "-a", "100", "-p"]
    out.set_volume(0.25)
    out.set_rate(120)
    assert out.command("x")[0][4:7] == ["120", "-a", "50"]       # runtime changes apply
    out.say("turning left", PRIORITY_INFO)
    assert wait_until(lambda: log.exists() and not out.is_speaking())
    size, *args = log.read_text().split()
    assert int(size) > 10_000 and "plughw:7,0" in args           # real audio reached the player
    out.close()


def test_player_failure_is_a_device_error(tmp_path):
    aplay, log = _fake_player(tmp_path, exit_code=1)
    out = _out(tmp_path, aplay=aplay)
    out.say("hello", PRIORITY_INFO)
    assert wait_until(lambda: log.exists())
    assert wait_until(lambda: out._error is not None)
    with pytest.raises(DeviceError, match="aplay exited with 1"):
        out.say("again", PRIORITY_INFO)
    out.close()


def test_urgent_message_cuts_and_newest_waiting_wins(tmp_path):
    aplay, log = _fake_player(tmp_path, seconds=1.0)
    out = _out(tmp_path, aplay=aplay)
    out.say("first information", PRIORITY_INFO)
    assert wait_until(lambda: out._playing is not None)
    out.say("second information", PRIORITY_INFO)       # waits behind the first ...
    out.say("third information", PRIORITY_INFO)        # ... and is replaced by the newest
    out.say("stop now", PRIORITY_SAFETY)               # cuts the first off at once
    assert wait_until(lambda: not out.is_speaking(), timeout_s=30)
    assert out.spoken == ["stop now"]                  # the cut one and the replaced ones never finished
    out.close()


def _speech_pcm(text, voice="en-us", speed=160, snr_db=25.0, seed=0):
    from robotapp.interaction.voice_eval import Item, render
    return render(Item(text, None, voice, 50, speed, "pink", snr_db, seed))


def test_speech_in_worker_endpoints_and_decodes_a_stream(espeak):
    from hal.linux.speech.listen import PocketsphinxSpeechIn, PocketsphinxSpeechInSettings
    from robotapp.interaction.commands import grammar_phrases
    from hal.linux.speech.recognizer import decode_pcm
    pieces = [_speech_pcm("turn left", seed=1), _speech_pcm("battery", seed=2)]
    # the worker must hear each piece as the one-shot decoder does (same endpointer, decoder)
    expected = [decode_pcm(p, 16000, grammar_phrases())[0] for p in pieces]
    assert all(expected)
    raw = (np.clip(np.concatenate(pieces), -1, 1) * 32767).astype("<i2").tobytes()
    dev = PocketsphinxSpeechIn(PocketsphinxSpeechInSettings(), BuildContext("<test>", clock=MonotonicClock()),
                               source=io.BytesIO(raw), phrases=grammar_phrases())
    heard = []
    assert wait_until(lambda: heard.extend(dev.poll()) or len(heard) >= 2 or not dev._thread.is_alive())
    heard.extend(dev.poll())
    dev.close()
    assert [u.text for u in heard if u.text] == expected
    assert heard[0].seq < heard[1].seq and heard[0].t_ns <= heard[1].t_ns


def test_arecord_failure_is_reported_by_poll(tmp_path):
    from hal.linux.speech.listen import PocketsphinxSpeechIn, PocketsphinxSpeechInSettings
    prog = tmp_path / "fake-arecord"
    prog.write_text("#!/bin/sh\necho 'arecord: main:830: audio open error: No such file or directory' >&2\nexit 1\n")
    prog.chmod(prog.stat().st_mode | stat.S_IEXEC)
    dev = PocketsphinxSpeechIn(PocketsphinxSpeechInSettings(arecord=str(prog)),
                               BuildContext("<test>", clock=MonotonicClock()))
    assert wait_until(lambda: not dev._thread.is_alive())
    with pytest.raises(DeviceError, match="arecord exited with 1: .*audio open error"):
        dev.poll()
    dev.close()


def test_cli_voice_prints_one_json_line(espeak, tmp_path, capsys):
    from robotapp.cli import main
    pcm = (np.clip(_speech_pcm("where am i", seed=3), -1, 1) * 32767).astype("<i2")
    path = tmp_path / "u.wav"
    with wave.open(str(path), "wb") as w:
        w.setnchannels(1), w.setsampwidth(2), w.setframerate(16000), w.writeframes(pcm.tobytes())
    assert main(["voice", "--wav", str(path)]) == 0
    line = capsys.readouterr().out.strip().splitlines()
    assert len(line) == 1
    got = json.loads(line[0])
    assert set(got) == {"text", "command", "confidence"}
    assert got["text"] == "where am i" and 0 <= got["confidence"] <= 1
    assert main(["voice", "--wav", str(tmp_path / "missing.wav")]) == 2
